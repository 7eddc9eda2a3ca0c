#pragma once
// Host shim: no interrupts to mask.
inline void cli() {}
inline void sei() {}
