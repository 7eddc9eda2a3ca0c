#pragma once
#include <cstdint>
struct ShimEEPROM {
  uint8_t mem[1024] = {0};
  uint8_t read(int a) { return mem[a]; }
  void update(int a, uint8_t v) { mem[a] = v; }
};
extern ShimEEPROM EEPROM;
