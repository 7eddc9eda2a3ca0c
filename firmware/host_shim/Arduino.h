// Host shim: just enough of the Arduino core to compile koopjax_pa.ino natively for tests.
// Serial is stdin/stdout (the test connects them to a pty); pin and valve changes are
// reported on stderr as "STATE pump=<pwm> vacuum=<pwm> valve=<mode>" lines.
#pragma once
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <unistd.h>
#include <fcntl.h>

inline unsigned long millis() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (unsigned long)(ts.tv_sec * 1000UL + ts.tv_nsec / 1000000UL);
}

struct ShimSerial {
  unsigned char buf[256];
  int head = 0, tail = 0;
  void begin(long) { fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK); }
  int available() {
    if (head == tail) {
      head = tail = 0;
      ssize_t n = ::read(0, buf, sizeof(buf));
      if (n > 0) tail = (int)n;
    }
    return tail - head;
  }
  int read() { return available() > 0 ? buf[head++] : -1; }
  void print(const char *s) { ::write(1, s, strlen(s)); }
  void print(char c) { ::write(1, &c, 1); }
};
extern ShimSerial Serial;

void shim_report();
extern int shim_pwm[16];
inline void analogWrite(int pin, int value) {
  if (pin >= 0 && pin < 16 && shim_pwm[pin] != value) { shim_pwm[pin] = value; shim_report(); }
}

inline char *dtostrf(double v, signed char width, unsigned char prec, char *out) {
  sprintf(out, "%*.*f", width, prec, v);
  return out;
}
