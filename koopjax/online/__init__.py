"""Online learning (paper Alg. 1, modelling part): refit on the last ``N_T`` pairs every step."""

from koopjax.online.buffer import PairBuffer, buffer_init, buffer_push, buffer_window
from koopjax.online.loop import online_predictions, online_scan
from koopjax.online.recursive import (RLSState, recursive_online_predictions, rls_downdate, rls_init,
                                     rls_predict, rls_update)
from koopjax.online.windows import pair_arrays, sliding_window

__all__ = ["PairBuffer", "RLSState", "buffer_init", "buffer_push", "buffer_window",
           "online_predictions", "online_scan", "pair_arrays", "recursive_online_predictions",
           "rls_downdate", "rls_init", "rls_predict",
           "rls_update", "sliding_window"]
