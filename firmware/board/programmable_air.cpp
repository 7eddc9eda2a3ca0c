// Board support for the Programmable-Air board: see programmable_air.h.
#include "programmable_air.h"

void initializePins() {
  Serial.begin(115200);
  analogReference(EXTERNAL);  // the sensor is read against the board's AREF
  for (uint8_t i = 0; i < 9; i++) {
    pinMode(valve[i], OUTPUT);
    digitalWrite(valve[i], LOW);
  }
  pinMode(13, OUTPUT);
  pinMode(btn[0], INPUT_PULLUP);
  pinMode(btn[1], INPUT_PULLUP);
  for (uint8_t i = 0; i < 2; i++) {
    pinMode(pump[i], OUTPUT);
    digitalWrite(pump[i], LOW);
  }
}

void setValve(int number, int position) {
  if (number < 1 || number > 9) return;
  digitalWrite(valve[number - 1], position == OPEN ? HIGH : LOW);
}

void setAllValves(int position) {
  for (int n = 1; n <= 9; n++) setValve(n, position);
}

void closeAllValves() { setAllValves(CLOSE); }

// Valve set i (1..3) with its atmosphere, pressure and vacuum valves open or closed.
static void set_valve_set(int i, int atmosphere, int pressure, int vacuum) {
  if (i < 1 || i > 3) return;
  setValve(3 * (i - 1) + 1, atmosphere);
  setValve(3 * (i - 1) + 2, pressure);
  setValve(3 * (i - 1) + 3, vacuum);
}

void blow(int i) { set_valve_set(i, CLOSE, OPEN, CLOSE); }
void vent(int i) { set_valve_set(i, OPEN, CLOSE, CLOSE); }
void ventQuick(int i) { set_valve_set(i, OPEN, OPEN, CLOSE); }
void suck(int i) { set_valve_set(i, CLOSE, CLOSE, OPEN); }

void switchOnPump(int num, int percentagePower) {
  if (num == 1 || num == 2) analogWrite(pump[num - 1], percentagePower * 255 / 100);
}

void switchOffPump(int num) {
  if (num == 1 || num == 2) digitalWrite(pump[num - 1], LOW);
}

void switchOnPumps(int percentagePower) {
  switchOnPump(1, percentagePower);
  switchOnPump(2, percentagePower);
}

void switchOffPumps() {
  switchOffPump(1);
  switchOffPump(2);
}

int readBtn(int i) { return (i == 1 || i == 2) ? !digitalRead(btn[i - 1]) : 0; }

int pa_read_pressure(int num, int times) {
  if (num < 1 || num > PA_SENSORS) return -1;
  if (times < 1) times = 1;
  long sum = 0;
  for (int k = 0; k < times; k++) sum += analogRead(sense[num - 1]);
  return (int)(sum / times);
}
