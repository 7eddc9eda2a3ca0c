#pragma once
// Host shim: the CPU never sleeps (main.cpp's loop pauses between calls instead).
#define SLEEP_MODE_IDLE 0
inline void set_sleep_mode(int) {}
inline void sleep_enable() {}
inline void sleep_disable() {}
inline void sleep_cpu() {}
