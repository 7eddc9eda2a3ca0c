// Host shim of the Programmable-Air library calls used by koopjax_pa.ino: the library's
// signatures and numbering (pumps 1..2 on D10/D11, valve sets 1..3, sensors 1..3), with valve
// changes reported on stderr. Like the library (and firmware/board/), only sensors 1..3
// exist: a constant out-of-range number fails the build, a run-time one aborts the program.
#pragma once
#include "Arduino.h"
const int pump[2] = {10, 11};
extern const char *shim_valve;
inline void initializePins() {}
inline void vent(int = 1) { shim_valve = "VENT"; shim_report(); }
inline void blow(int = 1) { shim_valve = "BLOW"; shim_report(); }
inline void suck(int = 1) { shim_valve = "SUCK"; shim_report(); }
inline void closeAllValves() { shim_valve = "HOLD"; shim_report(); }

void shim_sensor_number_out_of_range()
    __attribute__((error("readPressure: the Programmable-Air library numbers its pressure sensors 1..3")));
int shim_read_pressure(int num, int times);
inline int readPressure(int num = 1, int times = 1) {
  if (__builtin_constant_p(num) && (num < 1 || num > 3)) shim_sensor_number_out_of_range();
  return shim_read_pressure(num, times);
}
