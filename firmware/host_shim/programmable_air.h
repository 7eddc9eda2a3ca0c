// Host shim of the Programmable-Air library calls used by koopjax_pa.ino.
#pragma once
#include "Arduino.h"
extern const char *shim_valve;
inline void initializePins() {}
inline void vent() { shim_valve = "VENT"; shim_report(); }
inline void blow() { shim_valve = "BLOW"; shim_report(); }
inline void suck() { shim_valve = "SUCK"; shim_report(); }
inline void closeAllValves() { shim_valve = "HOLD"; shim_report(); }
int readPressure(int num = 0, int times = 1);
