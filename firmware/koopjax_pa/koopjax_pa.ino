// koopjax_pa: KJPA line-protocol firmware (version 1) for a Programmable-Air board.
//
// The protocol is specified in koopjax/hardware/protocol.py; the host driver is
// koopjax/hardware/programmable_air.py and koopjax/hardware/emulators/firmware.py
// implements the same rules in Python. This sketch itself is tested built for the host
// (firmware/host_shim) and built for the ATmega328P and run in simavr (firmware/Makefile,
// firmware/sim); see firmware/README.md.
//
// Safety, in order of precedence:
//   * boot, STOP, watchdog expiry: pumps off, valves vented, disarmed;
//   * SET only while armed and only 0 or inside [lo, hi] permille (LIMIT can only narrow
//     the compiled-in window 0..HARD_MAX_PERMILLE);
//   * software watchdog: armed and no well-formed command for wdog_ms -> stop + "0 EVT WDOG";
//   * AVR hardware watchdog (500 ms): a hung sketch resets the board, which boots vented.
//
// Needs the Programmable-Air Arduino library (programmable_air.h) for pin setup, valves and
// the pressure sensor; firmware/board/ has a board-support stand-in with the same calls and
// pin map, used by the Debian-only AVR build (firmware/Makefile). Pump PWM is written with analogWrite for 8-bit resolution (the
// library's switchOnPump takes whole percent, too coarse for a 20-35 % window).

#include <EEPROM.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include "programmable_air.h"

#define PROTO_VERSION 1
#define FW_VERSION "0.1.0"
#define MAX_LINE 64
#define HARD_MAX_PERMILLE 600
#define EEPROM_ID_ADDR 0
#define EEPROM_MAGIC_ADDR 1
#define EEPROM_MAGIC 0x4B  // 'K': the id byte has been written by SETID

// Pumps and sensor in the Programmable-Air library's numbering (programmable_air.h): pump 2 is
// the pressure pump (D11), pump 1 the vacuum pump (D10); sensors are numbered from 1 and
// sensor 1 (A3) is the board's own.
#define PRESSURE_PUMP_PIN (pump[1])
#define VACUUM_PUMP_PIN (pump[0])
#define PRESSURE_SENSOR 1
#define PRESSURE_SAMPLES 4

// Pressure sensor calibration: gauge kPa = (raw - ATM_RAW) * KPA_PER_COUNT. Measure ATM_RAW
// with the valves vented (firmware/README.md, "Calibration").
#define ATM_RAW 508
#define KPA_PER_COUNT 0.1220f

static char line[MAX_LINE + 1];
static uint8_t len = 0;
static bool overflow = false;
static bool armed = false;
static uint16_t lo_pm = 0, hi_pm = HARD_MAX_PERMILLE, pump_pm = 0;
static uint16_t wdog_ms = 1000;
static unsigned long last_cmd = 0;
static uint8_t board_id = 0;

static uint8_t xor_sum(const char *s, uint8_t n) {
  uint8_t c = 0;
  for (uint8_t i = 0; i < n; i++) c ^= (uint8_t)s[i];
  return c;
}

// Sends "<body>*CS\n".
static void send_line(const char *body) {
  char cs[4];
  uint8_t c = xor_sum(body, strlen(body));
  snprintf(cs, sizeof(cs), "%02X", c);
  Serial.print(body);
  Serial.print('*');
  Serial.print(cs);
  Serial.print('\n');
}

static void reply_ok(uint16_t seq, const char *fields) {
  char buf[MAX_LINE];
  if (fields && fields[0]) snprintf(buf, sizeof(buf), "%u OK %s", seq, fields);
  else snprintf(buf, sizeof(buf), "%u OK", seq);
  send_line(buf);
}

static void reply_err(uint16_t seq, uint8_t code, const char *name) {
  char buf[MAX_LINE];
  snprintf(buf, sizeof(buf), "%u ERR %u %s", seq, code, name);
  send_line(buf);
}

static void set_pump(uint16_t pm) {
  pump_pm = pm;
  analogWrite(PRESSURE_PUMP_PIN, (uint8_t)((uint32_t)pm * 255UL / 1000UL));
}

static void safe_state() {
  armed = false;
  set_pump(0);
  analogWrite(VACUUM_PUMP_PIN, 0);
  vent();
}

static float pressure_kpa() {
  return (readPressure(PRESSURE_SENSOR, PRESSURE_SAMPLES) - ATM_RAW) * KPA_PER_COUNT;
}

static bool parse_uint(const char *s, long *out) {
  if (!s || !*s) return false;
  char *end;
  long v = strtol(s, &end, 10);
  if (*end != '\0') return false;
  *out = v;
  return true;
}

static void handle_line() {
  line[len] = '\0';
  if (len && line[len - 1] == '\r') line[--len] = '\0';
  char *star = strrchr(line, '*');
  bool ok = star && (strlen(star) == 3);
  uint8_t want = 0;
  if (ok) {
    want = (uint8_t)strtol(star + 1, NULL, 16);
    ok = want == xor_sum(line, (uint8_t)(star - line));
    *star = '\0';
  }
  // split words
  char *words[6];
  uint8_t n = 0;
  for (char *tok = strtok(line, " "); tok && n < 6; tok = strtok(NULL, " ")) words[n++] = tok;
  long seq = 0;
  if (n < 1 || !parse_uint(words[0], &seq) || seq < 0 || seq > 9999) seq = 0;
  const char *verb = n > 1 ? words[1] : "";
  if (!ok) {
    if (strcmp(verb, "STOP") == 0) safe_state();  // stopping is always safe
    reply_err(seq, 1, "CHECKSUM");
    return;
  }
  if (seq == 0) { reply_err(0, 3, "BAD_ARG"); return; }
  uint8_t nargs = n - 2;
  long a = 0, b = 0;
  char fields[40];
  if (strcmp(verb, "ID") == 0 && nargs == 0) {
    last_cmd = millis();
    snprintf(fields, sizeof(fields), "KJPA %d %u %s", PROTO_VERSION, board_id, FW_VERSION);
    reply_ok(seq, fields);
  } else if (strcmp(verb, "PING") == 0 && nargs == 0) {
    last_cmd = millis();
    reply_ok(seq, "");
  } else if (strcmp(verb, "STOP") == 0 && nargs == 0) {
    last_cmd = millis();
    safe_state();
    reply_ok(seq, "");
  } else if (strcmp(verb, "ARM") == 0 && nargs == 0) {
    last_cmd = millis();
    armed = true;
    closeAllValves();
    reply_ok(seq, "");
  } else if (strcmp(verb, "READ") == 0 && nargs == 0) {
    last_cmd = millis();
    dtostrf(pressure_kpa(), 1, 1, fields);
    reply_ok(seq, fields);
  } else if (strcmp(verb, "SET") == 0 && nargs == 1) {
    if (!parse_uint(words[2], &a)) { reply_err(seq, 3, "BAD_ARG"); return; }
    last_cmd = millis();
    if (!armed) { reply_err(seq, 6, "NOT_ARMED"); return; }
    if (a != 0 && (a < lo_pm || a > hi_pm)) { reply_err(seq, 4, "RANGE"); return; }
    set_pump((uint16_t)a);
    if (a > 0) blow(); else closeAllValves();
    dtostrf(pressure_kpa(), 1, 1, fields);
    reply_ok(seq, fields);
  } else if (strcmp(verb, "LIMIT") == 0 && nargs == 2) {
    if (!parse_uint(words[2], &a) || !parse_uint(words[3], &b)) { reply_err(seq, 3, "BAD_ARG"); return; }
    last_cmd = millis();
    if (a < 0 || a > b || b > HARD_MAX_PERMILLE) { reply_err(seq, 4, "RANGE"); return; }
    lo_pm = (uint16_t)a; hi_pm = (uint16_t)b;
    reply_ok(seq, "");
  } else if (strcmp(verb, "WDOG") == 0 && nargs == 1) {
    if (!parse_uint(words[2], &a)) { reply_err(seq, 3, "BAD_ARG"); return; }
    last_cmd = millis();
    if (a < 100 || a > 5000) { reply_err(seq, 4, "RANGE"); return; }
    wdog_ms = (uint16_t)a;
    reply_ok(seq, "");
  } else if (strcmp(verb, "VALVE") == 0 && nargs == 1) {
    last_cmd = millis();
    const char *m = words[2];
    bool is_vent = strcmp(m, "VENT") == 0;
    if (!is_vent && strcmp(m, "BLOW") && strcmp(m, "HOLD") && strcmp(m, "SUCK")) { reply_err(seq, 3, "BAD_ARG"); return; }
    if (!is_vent && !armed) { reply_err(seq, 6, "NOT_ARMED"); return; }
    if (is_vent) vent();
    else if (strcmp(m, "BLOW") == 0) blow();
    else if (strcmp(m, "SUCK") == 0) suck();
    else closeAllValves();
    reply_ok(seq, "");
  } else if (strcmp(verb, "SETID") == 0 && nargs == 1) {
    if (!parse_uint(words[2], &a)) { reply_err(seq, 3, "BAD_ARG"); return; }
    last_cmd = millis();
    if (armed) { reply_err(seq, 7, "ARMED"); return; }
    if (a < 1 || a > 9) { reply_err(seq, 4, "RANGE"); return; }
    board_id = (uint8_t)a;
    EEPROM.update(EEPROM_ID_ADDR, board_id);
    EEPROM.update(EEPROM_MAGIC_ADDR, EEPROM_MAGIC);
    reply_ok(seq, "");
  } else if (!strcmp(verb, "ID") || !strcmp(verb, "PING") || !strcmp(verb, "STOP") || !strcmp(verb, "ARM") ||
             !strcmp(verb, "READ") || !strcmp(verb, "SET") || !strcmp(verb, "LIMIT") || !strcmp(verb, "WDOG") ||
             !strcmp(verb, "VALVE") || !strcmp(verb, "SETID")) {
    reply_err(seq, 3, "BAD_ARG");  // known verb, wrong number of arguments
  } else {
    reply_err(seq, 2, "UNKNOWN");
  }
}

// Idles the CPU until the next interrupt (a UART byte, the 1 ms timer tick): between lines the
// loop has nothing to do. Timers (pump PWM, millis) and the UART run on in idle mode. The check
// runs with interrupts off and sei() takes effect only after sleep_cpu(), so a byte that arrives
// just before cannot be slept through.
static void idle_until_interrupt() {
  cli();
  if (Serial.available() == 0) {
    sleep_enable();
    sei();
    sleep_cpu();
    sleep_disable();
  }
  sei();
}

void setup() {
  MCUSR = 0;
  wdt_disable();
  initializePins();
  safe_state();
  board_id = EEPROM.read(EEPROM_MAGIC_ADDR) == EEPROM_MAGIC ? EEPROM.read(EEPROM_ID_ADDR) : 0;
  Serial.begin(115200);
  char buf[24];
  snprintf(buf, sizeof(buf), "0 EVT BOOT %u", board_id);
  send_line(buf);
  last_cmd = millis();
  set_sleep_mode(SLEEP_MODE_IDLE);
  wdt_enable(WDTO_500MS);
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\n') {
      if (overflow) reply_err(0, 5, "TOO_LONG");
      else handle_line();
      len = 0;
      overflow = false;
    } else if (len < MAX_LINE - 1) {
      line[len++] = c;
    } else {
      overflow = true;  // keep reading until the newline, then reject the whole line
    }
  }
  if (armed && (millis() - last_cmd) > wdog_ms) {
    safe_state();
    send_line("0 EVT WDOG");
  }
  idle_until_interrupt();
}
