// Host build of the firmware: g++ -I firmware/host_shim -include Arduino.h -x c++ koopjax_pa.ino main.cpp
// Environment: KJPA_EEPROM_ID (a provisioned board id), KJPA_RAW (pressure ADC value).
#include "Arduino.h"
#include "EEPROM.h"

ShimSerial Serial;
ShimEEPROM EEPROM;
int shim_pwm[16] = {0};
const char *shim_valve = "UNSET";

void shim_report() {
  fprintf(stderr, "STATE pump=%d vacuum=%d valve=%s\n", shim_pwm[11], shim_pwm[10], shim_valve);
  fflush(stderr);
}

// Sensor 1 (the board's own) reads KJPA_RAW; sensors 2 and 3 are unconnected (0 counts).
int shim_read_pressure(int num, int) {
  if (num < 1 || num > 3) {
    fprintf(stderr, "SHIM FAULT readPressure(%d): no such sensor, the library numbers sensors 1..3\n", num);
    abort();
  }
  if (num != 1) return 0;
  const char *raw = getenv("KJPA_RAW");
  return raw ? atoi(raw) : 508;
}

void setup();
void loop();

int main() {
  const char *id = getenv("KJPA_EEPROM_ID");
  if (id) { EEPROM.update(0, (uint8_t)atoi(id)); EEPROM.update(1, 0x4B); }
  setup();
  for (;;) { loop(); usleep(200); }
}
