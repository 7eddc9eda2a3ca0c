// Board support for the Programmable-Air board (Arduino Nano, ATmega328P), for the AVR build
// of koopjax_pa (firmware/Makefile).
//
// It offers the calls and numbering of the Programmable-Air Arduino library (the PCB v0.6 pin
// map that the library's source selects) so that koopjax_pa.ino builds unchanged against
// either: pumps are numbered 1..2 (1: vacuum on D10, 2: pressure on D11), valve sets 1..3
// (the board's own set is 1), pressure sensors 1..3 (the board's own sensor, on A3, is 1).
// The library's NeoPixel LED driver, button and load helpers the sketch does not use are
// left out.
#pragma once
#include <Arduino.h>

#define OPEN 1
#define CLOSE 0

// Pins, in the library's order. Per valve set: atmosphere, pressure, vacuum.
const int pump[2] = {10, 11};
const int valve[9] = {6, 5, 4, 9, 8, 7, A0, A1, A4};
const int sense[3] = {A3, A2, A5};
const int btn[2] = {3, 2};

#define PA_SENSORS 3

// Called only when a constant sensor number is out of range: the build then fails here.
void pa_sensor_number_out_of_range()
    __attribute__((error("readPressure: the Programmable-Air library numbers its pressure sensors 1..3")));
int pa_read_pressure(int num, int times);

// Mean of `times` ADC readings (counts, 0..1023) of sensor `num` (1..3; 1 is the board's own
// sensor). The library indexes its pin table with num - 1 unchecked; here a constant number
// outside 1..3 fails the build and a run-time one returns -1 (no such sensor).
inline int readPressure(int num = 1, int times = 1) {
  if (__builtin_constant_p(num) && (num < 1 || num > PA_SENSORS)) pa_sensor_number_out_of_range();
  return pa_read_pressure(num, times);
}

void initializePins();
void setValve(int number, int position);  // number 1..9
void setAllValves(int position);
void closeAllValves();
void blow(int i = 1);   // valve set i: pressure side open
void vent(int i = 1);   // valve set i: atmosphere open
void ventQuick(int i = 1);
void suck(int i = 1);   // valve set i: vacuum side open
void switchOnPump(int num, int percentagePower = 100);
void switchOffPump(int num);
void switchOnPumps(int percentagePower = 100);
void switchOffPumps();
int readBtn(int i);
