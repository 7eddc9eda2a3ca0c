#pragma once
#define WDTO_500MS 5
inline void wdt_enable(int) {}
inline void wdt_disable() {}
inline void wdt_reset() {}
static unsigned char MCUSR;
