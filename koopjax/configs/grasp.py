"""The grasping experiment (paper §V-D, Table III) on the simulator.

Run: ``koopjax grasp --config configs/grasp.py --out runs/grasp`` (``--quick`` for a smoke
run). Every key can be overridden, e.g. ``--config.trials=3 --config.methods=online_acd_edmd``.

The desired trajectory is the same for every object (as in the paper): the hand-designed PWM
schedule below, played once on the plate *without an object*, gives each tip's free-space
path; the MPC tracks the tips' ``z`` (the dictionary's coordinate) along it. With an object in
the way the fingers cannot reach that path, and the controller decides how hard to press.
The open-loop baseline plays the schedule itself.
"""

import ml_collections

from koopjax.configs import sim as _sim


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.threads = 2                      # worker threads (one simulator each)
    c.objects = (1, 2, 3, 4, 5, 6)
    c.plates = ("symmetric", "asymmetric")
    c.trials = 10                      # per object and plate
    c.steps = 20                       # controller periods before the lift (10 s at 2 Hz)
    c.hold_s = 3.0                     # hold after the lift (paper: 3 s)
    c.methods = ("online_acd_edmd", "open_loop", "offline_acd_edmd", "online_sindy", "adaptive_acd_edmd")
    c.dtype = "float32"
    c.input_fingers = "1,3;2"          # fingers each board drives (DESIGN.md §3: board 1 fingers 1 and 3)

    # Desired trajectory: the PWM schedule (waypoints, linear in between) and what is tracked.
    r = ml_collections.ConfigDict()
    r.kind = "free_space_schedule"     # or "blend" (smooth step from rest by goal_dz_mm) or "waypoints"
    r.schedule_times_s = (0.0, 2.5, 6.0)
    r.schedule_duties = (0.22, 0.22, 0.32)   # both boards alike
    r.goal_dz_mm = (25.0, 25.0, 25.0)  # blend only: rise of each tip's z, mm
    r.ramp_s = 5.0                     # blend only
    r.waypoint_times_s = (0.0,)        # waypoints only: times, s
    r.waypoints_mm = ((0.0,) * 9,)     # waypoints only: (W, 9) tip positions, mm (measure on the rig)
    r.tracked = (2, 5, 8)              # z1, z2, z3
    r.weight_mm = 10.0                 # a tracking error of this many mm costs 1 per step
    r.plates = ml_collections.ConfigDict()   # {plate: keys of this block that plate changes}; none here
    c.reference = r

    # Alg. 1 controller and MPC (paper: N_T = 5, H_p = 3; PWM box 20-35 %).
    m = ml_collections.ConfigDict()
    m.n_t = 5
    m.horizon = 3
    m.initial_steps = 5                # M random valid inputs first
    m.initial_duty = ml_collections.FieldReference(None, field_type=float)  # None: random; else this duty
    m.u_min = 0.20
    m.u_max = 0.35
    m.iterations = 40
    m.learning_rate = 0.1
    m.effort_weight = 0.0              # no pull toward low duty: pressing is the point of a grasp
    m.effort_duty = ml_collections.FieldReference(None, field_type=float)  # duty the effort term pulls
                                       # toward; None = u_min
    m.rate_weight = 0.1
    m.terminal_weight = 1.0
    m.trust_radius = 0.0               # 0 = off; else max move from the shifted last plan, fraction of the box
    m.rate_limit = 0.0                 # 0 = off; else max |u_t - u_{t-1}|, fraction of the box per sample
    m.contact_lag_mm = 0.0             # 0 = off; else a tip trailing its reference by more than this is in
    m.indentation_mm = 0.0             # contact, and its targets are capped this far past the contact point
    m.uncertainty_weight = 0.0         # 0 = off; else w * the window fit's leverage psi^T (Psi^T Psi + ridge N_T I)^-1 psi
                                       # summed along the plan (koopjax/control/uncertainty.py)
    c.mpc = m

    # adaptive_acd_edmd: the online refit anchored to the offline model (fitted as
    # offline_acd_edmd's), and its own MPC settings laid over `mpc` (the paper's rows keep theirs).
    # Values chosen by experiments/grasp_study.py on training seeds 1-3, never on seed 0.
    a = ml_collections.ConfigDict()
    a.estimator = "prior"              # K = argmin |Psi K - Y|^2 + ridge |K - K_offline|^2; "recursive": K_previous
    a.ridge = 10.0                     # prior/recursive: per mean-squared residual (as edmd.ridge);
                                       # gated/kalman: per summed squared feature (estimators/adaptive.py)
    a.prior_weight = 0.0               # bayesian: share beta of the offline Gram kept as prior precision
    a.threshold = 0.01                 # gated: excitation below which a direction keeps the offline model
    a.process_noise = 0.1              # kalman: random-walk variance per step
    a.forgetting = 1.0                 # kalman: forgetting factor
    a.monotone = False                 # discard a refit in which a board's duty lowers a finger it drives
    a.structured = False               # True: fits (the prior's included) respect input_fingers, a board's
                                       # duty may move only the fingers it drives (ahead at the shared
                                       # reference with the old offline fit, behind at this one: README)
    a.mpc = ml_collections.ConfigDict(dict(   # any key of `mpc`; these override it for this method
        n_t=5, horizon=3, iterations=40, rate_weight=0.1, effort_weight=0.0, effort_duty=None,
        trust_radius=0.0, rate_limit=0.0, contact_lag_mm=0.0, indentation_mm=0.0, uncertainty_weight=0.0,
        # Closes at a fixed duty for 3 steps instead of 5 random inputs (the offline prior needs no
        # excitation): +7 of 540 on the training seeds, +13 of 360 on seeds 13-18 (README).
        initial_steps=3, initial_duty=0.30))
    # Any key of `reference`; these override it for this method only (the paper's rows, the open
    # loop and the other baselines track `reference`). A shallower free-space path (final duty
    # 0.29 instead of 0.32) presses soft objects less; 0.27 loses the weighted box (README). On
    # the asymmetric plate board 1 feeds the two side-by-side fingers that face finger 2 alone:
    # its final duty 0.28 squeezes the plush orange out less (README).
    a.reference = ml_collections.ConfigDict(dict(
        schedule_times_s=(0.0, 2.5, 6.0),
        schedule_duties=(0.22, 0.22, 0.29),
        plates=ml_collections.ConfigDict(dict(asymmetric=ml_collections.ConfigDict(dict(
            schedule_duties=((0.22, 0.22), (0.22, 0.22), (0.28, 0.29))))))))
    c.adaptive = a

    # Models.
    e = ml_collections.ConfigDict()
    # Fixed normalisation of the dictionary: the tips' workspace, mm, plate frame (tips hang
    # at z ~ -100 mm and rise toward the plate when pressurised; x, y within the plate's reach).
    e.xy_bounds_mm = (-80.0, 80.0)
    e.z_bounds_mm = (-110.0, -50.0)
    e.rcond = 1e-6
    e.ridge = 1e-6
    e.prior = "none"                   # "previous": ridge toward the last window's model
    e.structured = False               # the paper's fits are unconstrained; True: respect input_fingers
    c.edmd = e
    s = ml_collections.ConfigDict()
    s.alpha = 1e-3
    s.solver = "admm"                  # admm | fista
    s.num_iters = 60                   # the solver's default accuracy (models/sindy.py)
    c.sindy = s
    o = ml_collections.ConfigDict()   # offline baseline: unloaded constant-PWM sets
    o.n_sets = 16
    o.duration_s = 16.0
    o.filter_window = 5
    o.modes = ("pressurise", "depressurise")   # which of the sets the model is fitted on (paper: both)
    # The offline fit's ridge and tolerance: the pinv with the default rule (rcond None: keep Gram
    # eigenvalues above 10 N eps of the largest), chosen by grasp_study.py on seeds 1-3 and 7-12
    # over ridge 1e-6 / rcond 1e-6, which keeps directions inside float32 rounding.
    o.ridge = 0.0
    o.rcond = ml_collections.FieldReference(None, field_type=float)
    c.offline = o

    c.sim = _sim.sim_block()
    c.plots = True
    return c


# The blocks a rig's ``controller`` block carries (configs/rig.py), so that every controller setting
# can be changed from the command line there (``--config.controller.adaptive.mpc.initial_duty=None``).
CONTROLLER_BLOCKS = ("mpc", "adaptive", "reference", "edmd", "sindy", "offline")


def controller_blocks() -> dict:
    """``{name: block}``: copies of this config's :data:`CONTROLLER_BLOCKS`, as defaults of a rig's controller."""
    c = get_config()
    return {name: c[name] for name in CONTROLLER_BLOCKS}
