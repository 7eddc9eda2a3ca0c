// SPDX-License-Identifier: GPL-3.0-or-later
//
// kjpa_sim: runs the koopjax_pa ELF on a simulated ATmega328P (simavr) behind a pseudo-terminal.
//
// A test tool, kept apart from the koopjax package: it links simavr, which is GPL-3.0, so this
// file is GPL-3.0-or-later too. Built by `make -C firmware sim`.
//
//   kjpa_sim ELF [--eeprom-id N] [--adc COUNTS] [--no-reset-on-open]
//
// The board:
//   * ATmega328P at 16 MHz, VCC = AVCC = AREF = 5 V (the sketch reads against AREF);
//   * USART0 bridged to a pty (its path is the first line on stdout). Every open of the pty
//     resets the MCU, standing in for the DTR reset of a Nano's USB-serial chip; while no one
//     has the pty open, what the MCU sends is dropped;
//   * simulated time is paced to wall time (simavr alone free-runs several times too fast,
//     which would make millis() and both watchdogs wrong); when the host cannot keep up, the
//     simulation runs flat out until it has caught up, and `stats` reports the largest lag;
//   * the board id (--eeprom-id) is written to EEPROM at power-on, address 0 = id and
//     address 1 = 0x4B, the layout koopjax_pa.ino uses; EEPROM survives resets;
//   * the pressure sensor (sensor 1 of the Programmable-Air library, on A3) reads --adc counts.
//
// Reports, one line each on stdout (cycle = simulated CPU cycles since power-on, 16 per us):
//   PTY <path>
//   RESET cycle=C cause=power|open|command|watchdog
//   STATE cycle=C pump=P vacuum=V valve=MODE   pump PWM (0..255 on D11, D10) and valves
//                                               (D6 atmosphere, D5 pressure, D4 vacuum) as
//                                               BLOW, HOLD, VENT, SUCK, VENTQUICK or MIXED;
//                                               looked at every 100 us of simulated time
//                                               and whenever the MCU goes idle
//   RX cycle=C                                  a host line's '\n' reaches the UART data register
//   TX first=C end=C line=TEXT                  a line the MCU wrote to its UART
//   HANG cycle=C pc=0xADDR
//   ADC cycle=C channel=N counts=K mv=MV
//   EEPROM addr=A value=V
//   STATS cycle=C sim_s=S wall_s=W lag_max_ms=L slips=N
// Commands, one per line on stdin:
//   adc <channel 0..7> <counts 0..1023>   set an analog input
//   reset                                 reset the MCU (the reset pin)
//   hang                                  jump to avr-libc's __stop_program with interrupts off:
//                                         the sketch stops, only the hardware watchdog can
//                                         bring it back
//   eeprom <addr>                         report one EEPROM byte
//   stats                                 report the pacing
//   quit                                  (end of stdin too)

#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/inotify.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_eeprom.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_core.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"

#define F_CPU 16000000UL
#define SLICE_CYCLES 1600    // 100 us: how often pins, the pty and stdin are looked at
#define MAX_LAG_NS 1000000000LL  // further behind than this: give up catching up (a slip)
#define EEPROM_MAGIC 0x4B

// ATmega328P data-space addresses of the registers read to report the pins.
enum {
  R_DDRB = 0x24, R_PORTB = 0x25, R_DDRD = 0x2A, R_PORTD = 0x2B,
  R_TCCR1A = 0x80, R_OCR1BL = 0x8A, R_TCCR2A = 0xB0, R_OCR2A = 0xB3,
  R_UCSR0A = 0xC0, R_UBRR0L = 0xC4, R_UBRR0H = 0xC5,
};

static avr_t *avr;
static elf_firmware_t fw;
static int master = -1, opens = -1;  // opens: inotify on the slave's path
static bool slave_open = false, reset_on_open = true;
static int open_count = 0;  // open file descriptions of the pty's slave, from inotify
static const char *pending_cause = "power";
static void (*core_reset)(struct avr_t *);
static uint32_t stop_pc = 0;
static avr_irq_t *uart_in, *adc_in;

static uint8_t rxbuf[4096];  // host -> MCU bytes not yet handed to the UART
static size_t rx_len = 0;
static bool uart_full = false;
static avr_cycle_count_t rx_model = 0;  // when the last byte handed over reaches UDR0

static uint8_t txout[4096];  // MCU -> host bytes not yet written to the pty
static size_t tx_len = 0;
static char txline[128];
static size_t txline_len = 0;
static avr_cycle_count_t txline_first = 0;

static struct { int pump, vacuum; const char *valve; } last_state = {-1, -1, ""};

static int64_t wall0_ns, sim_offset_ns = 0, lag_max_ns = 0;
static long slips = 0;

static int64_t now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static int64_t sim_ns(void) { return (int64_t)(avr->cycle * 1000ULL / (F_CPU / 1000000ULL)) + sim_offset_ns; }

// One simavr byte time on USART0 as configured now (simavr counts a parity bit always).
static avr_cycle_count_t uart_cycles_per_byte(void) {
  uint32_t ubrr = avr->data[R_UBRR0L] | ((avr->data[R_UBRR0H] & 0x0F) << 8);
  uint32_t per_bit = (ubrr + 1) * 8 * ((avr->data[R_UCSR0A] & 0x02) ? 1 : 2);
  return (avr_cycle_count_t)per_bit * 11;
}

// --- time ----------------------------------------------------------------------------------------
// simavr's own sleep callback blocks in usleep() while the MCU idles; the pacing below does
// that job and must stay responsive to the host, so idling only skips cycles, and a tick every
// slice keeps each skip short (a host byte then waits at most a slice to be handed over).
static void no_sleep(struct avr_t *a, avr_cycle_count_t how_long) { (void)a, (void)how_long; }

static avr_cycle_count_t tick(struct avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a, (void)param;
  return when + SLICE_CYCLES;
}

// --- MCU reset -------------------------------------------------------------------------------
static void on_reset(struct avr_t *a) {
  if (core_reset) core_reset(a);
  avr_cycle_timer_register(a, SLICE_CYCLES, tick, NULL);  // a reset cancels every cycle timer
  const char *cause = pending_cause ? pending_cause : "watchdog";  // nothing else resets on its own
  pending_cause = NULL;
  printf("RESET cycle=%llu cause=%s\n", (unsigned long long)a->cycle, cause);
  last_state.valve = "";  // report the pins afresh
  txline_len = 0;
}

static void reset_mcu(const char *cause) {
  pending_cause = cause;
  avr_reset(avr);
}

// --- UART ------------------------------------------------------------------------------------
static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  uint8_t c = (uint8_t)value;
  if (slave_open && tx_len < sizeof(txout)) txout[tx_len++] = c;
  if (txline_len == 0) txline_first = avr->cycle;
  if (c == '\n') {
    txline[txline_len] = '\0';
    printf("TX first=%llu end=%llu line=%s\n", (unsigned long long)txline_first, (unsigned long long)avr->cycle,
           txline);
    txline_len = 0;
  } else if (txline_len < sizeof(txline) - 1) {
    txline[txline_len++] = (c >= ' ' && c < 0x7F) ? (char)c : '?';
  }
}

static void on_uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  if (value) uart_full = true;
}

static void on_uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq, (void)param;
  if (value) uart_full = false;
}

static void feed_uart(void) {
  size_t n = 0;
  while (n < rx_len && !uart_full) {
    uint8_t c = rxbuf[n++];
    avr_cycle_count_t cpb = uart_cycles_per_byte();
    avr_cycle_count_t earliest = avr->cycle + cpb;
    rx_model = rx_model + cpb > earliest ? rx_model + cpb : earliest;
    avr_raise_irq(uart_in, c);
    if (c == '\n') printf("RX cycle=%llu\n", (unsigned long long)rx_model);
  }
  memmove(rxbuf, rxbuf + n, rx_len - n);
  rx_len -= n;
}

static void flush_tx(void) {
  size_t done = 0;
  while (done < tx_len) {
    ssize_t w = write(master, txout + done, tx_len - done);
    if (w <= 0) break;  // the host is not reading: what does not fit is dropped, as on a real link
    done += (size_t)w;
  }
  tx_len = 0;
}

// --- pins ------------------------------------------------------------------------------------
static int bit(int addr, int b) { return (avr->data[addr] >> b) & 1; }

// PWM on an output pin: the compare value while its compare output is on, else 0 or 255.
static int pwm_level(int ddr, int port, int b, int tccr, int com_bit, int ocr) {
  if (!bit(ddr, b)) return 0;  // an input: the pump driver is off
  if (bit(tccr, com_bit)) return avr->data[ocr];
  return bit(port, b) ? 255 : 0;
}

static int driven_high(int ddr, int port, int b) { return bit(ddr, b) && bit(port, b); }

static void report_pins(void) {
  int pump = pwm_level(R_DDRB, R_PORTB, 3, R_TCCR2A, 7, R_OCR2A);     // D11 = PB3 = OC2A
  int vacuum = pwm_level(R_DDRB, R_PORTB, 2, R_TCCR1A, 5, R_OCR1BL);  // D10 = PB2 = OC1B
  int atm = driven_high(R_DDRD, R_PORTD, 6), pres = driven_high(R_DDRD, R_PORTD, 5),
      vac = driven_high(R_DDRD, R_PORTD, 4);
  const char *valve = "MIXED";
  if (!atm && !pres && !vac) valve = "HOLD";
  else if (atm && !pres && !vac) valve = "VENT";
  else if (!atm && pres && !vac) valve = "BLOW";
  else if (!atm && !pres && vac) valve = "SUCK";
  else if (atm && pres && !vac) valve = "VENTQUICK";
  if (pump != last_state.pump || vacuum != last_state.vacuum || strcmp(valve, last_state.valve) != 0) {
    last_state.pump = pump, last_state.vacuum = vacuum, last_state.valve = valve;
    printf("STATE cycle=%llu pump=%d vacuum=%d valve=%s\n", (unsigned long long)avr->cycle, pump, vacuum, valve);
  }
}

// --- analog inputs and EEPROM ------------------------------------------------------------------
static void set_adc(int channel, int counts) {
  // simavr converts millivolts to counts as mv * 1023 / AREF; take the smallest mv giving `counts`.
  uint32_t mv = (uint32_t)(((uint64_t)counts * avr->aref + 1022) / 1023);
  avr_raise_irq(adc_in + channel, mv);
  printf("ADC cycle=%llu channel=%d counts=%d mv=%u\n", (unsigned long long)avr->cycle, channel, counts, mv);
}

static int eeprom_byte(int addr) {
  uint8_t v = 0;
  avr_eeprom_desc_t d = {.ee = &v, .offset = (uint16_t)addr, .size = 1};
  avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &d);
  return d.ee ? d.ee[0] : -1;  // GET points .ee into simavr's own copy
}

static void hang(void) {
  avr_sreg_set(avr, S_I, 0);
  avr->pc = stop_pc;
  avr->state = cpu_Running;  // it may have been idle, waiting for an interrupt
  printf("HANG cycle=%llu pc=0x%04x\n", (unsigned long long)avr->cycle, stop_pc);
}

static uint32_t find_stop_pc(void) {
  for (uint32_t i = 0; i < fw.symbolcount; i++)
    if (strcmp(fw.symbol[i]->symbol, "__stop_program") == 0) return fw.symbol[i]->addr;
  for (uint32_t a = 0; a + 1 < fw.flashsize; a += 2)  // else the first `rjmp .-2` (0xCFFF)
    if (fw.flash[a] == 0xFF && fw.flash[a + 1] == 0xCF) return a;
  fprintf(stderr, "kjpa_sim: no __stop_program (or rjmp .-2) in the ELF: cannot inject a hang\n");
  return 0;
}

// --- host side -----------------------------------------------------------------------------------
static bool command(char *line) {
  int a = 0, b = 0;
  if (sscanf(line, "adc %d %d", &a, &b) == 2 && a >= 0 && a < 8 && b >= 0 && b <= 1023) set_adc(a, b);
  else if (strncmp(line, "reset", 5) == 0) reset_mcu("command");
  else if (strncmp(line, "hang", 4) == 0) hang();
  else if (sscanf(line, "eeprom %d", &a) == 1 && a >= 0 && a < 1024) printf("EEPROM addr=%d value=%d\n", a, eeprom_byte(a));
  else if (strncmp(line, "stats", 5) == 0)
    printf("STATS cycle=%llu sim_s=%.6f wall_s=%.6f lag_max_ms=%.3f slips=%ld\n", (unsigned long long)avr->cycle,
           sim_ns() * 1e-9, (now_ns() - wall0_ns) * 1e-9, lag_max_ns * 1e-6, slips);
  else if (strncmp(line, "quit", 4) == 0) return false;
  else printf("ERROR unknown command: %s\n", line);
  return true;
}

static char cmdbuf[256];
static size_t cmd_len = 0;

static bool read_stdin(void) {
  char chunk[256];
  ssize_t n = read(0, chunk, sizeof(chunk));
  if (n == 0) return false;  // the test (or koopjax) went away
  if (n < 0) return errno == EAGAIN || errno == EINTR;
  for (ssize_t i = 0; i < n; i++) {
    if (chunk[i] == '\n') {
      cmdbuf[cmd_len] = '\0';
      cmd_len = 0;
      if (!command(cmdbuf)) return false;
    } else if (cmd_len < sizeof(cmdbuf) - 1) {
      cmdbuf[cmd_len++] = chunk[i];
    }
  }
  return true;
}

// Looks at stdin and the pty, waiting up to `wait_ns`. False when it is time to stop.
static bool host_io(int64_t wait_ns) {
  struct pollfd fds[3] = {{.fd = 0, .events = POLLIN}, {.fd = opens, .events = POLLIN},
                          {.fd = master, .events = POLLIN}};
  // A pty master with no slave open reports POLLHUP at once: only wait on it while open.
  struct timespec ts = {wait_ns / 1000000000LL, wait_ns % 1000000000LL};
  if (ppoll(fds, slave_open ? 3 : 2, &ts, NULL) < 0 && errno != EINTR) return false;
  if (fds[0].revents & (POLLIN | POLLHUP)) {
    if (!read_stdin()) return false;
  }
  if (fds[1].revents & POLLIN) {
    // inotify queues every open and close of the port, so a close and a quick re-open still
    // reset the MCU, as the DTR pulse would.
    char ev[16 * (sizeof(struct inotify_event) + 16)];
    ssize_t n_ev;
    bool opened = false;
    while ((n_ev = read(opens, ev, sizeof(ev))) > 0) {
      for (char *e = ev; e < ev + n_ev; e += sizeof(struct inotify_event) + ((struct inotify_event *)e)->len) {
        uint32_t mask = ((struct inotify_event *)e)->mask;
        if (mask & IN_OPEN) opened = true, open_count++;
        if (mask & (IN_CLOSE_WRITE | IN_CLOSE_NOWRITE)) open_count--;
      }
    }
    slave_open = open_count > 0;
    if (opened || !slave_open) rx_len = tx_len = 0;
    if (opened && reset_on_open) reset_mcu("open");
  }
  if (slave_open && (fds[2].revents & POLLIN) && rx_len < sizeof(rxbuf)) {
    ssize_t n = read(master, rxbuf + rx_len, sizeof(rxbuf) - rx_len);
    if (n > 0) rx_len += (size_t)n;
  }
  return true;
}

static void usage(void) {
  fprintf(stderr, "usage: kjpa_sim ELF [--eeprom-id N] [--adc COUNTS] [--no-reset-on-open]\n");
  exit(2);
}

int main(int argc, char **argv) {
  const char *elf = NULL;
  int eeprom_id = -1, adc_counts = 508;
  for (int i = 1; i < argc; i++) {
    if (strcmp(argv[i], "--eeprom-id") == 0 && i + 1 < argc) eeprom_id = atoi(argv[++i]);
    else if (strcmp(argv[i], "--adc") == 0 && i + 1 < argc) adc_counts = atoi(argv[++i]);
    else if (strcmp(argv[i], "--no-reset-on-open") == 0) reset_on_open = false;
    else if (argv[i][0] != '-' && !elf) elf = argv[i];
    else usage();
  }
  if (!elf) usage();
  setvbuf(stdout, NULL, _IOLBF, 0);
  signal(SIGPIPE, SIG_IGN);

  // simavr chats on stdout while loading; stdout carries the reports, so send that to stderr.
  int saved_stdout = dup(1);
  dup2(2, 1);
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "kjpa_sim: cannot read ELF %s\n", elf);
    return 1;
  }
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) return 1;
  avr_init(avr);
  avr->log = LOG_ERROR;
  avr->frequency = F_CPU;
  avr->vcc = avr->avcc = avr->aref = 5000;
  avr_load_firmware(avr, &fw);
  fflush(stdout);
  dup2(saved_stdout, 1);
  close(saved_stdout);
  stop_pc = find_stop_pc();
  core_reset = avr->reset;
  avr->reset = on_reset;
  avr->sleep = no_sleep;

  int slave = -1;
  if (openpty(&master, &slave, NULL, NULL, NULL) != 0) {
    perror("kjpa_sim: openpty");
    return 1;
  }
  struct termios tio;
  tcgetattr(slave, &tio);
  cfmakeraw(&tio);
  tcsetattr(slave, TCSANOW, &tio);
  const char *path = ttyname(slave);
  opens = inotify_init1(IN_NONBLOCK);
  if (opens < 0 || inotify_add_watch(opens, path, IN_OPEN | IN_CLOSE_WRITE | IN_CLOSE_NOWRITE) < 0) {
    perror("kjpa_sim: inotify on the pty");
    return 1;
  }
  open_count = 1;  // ours, until the close below (whose event is queued like any other)
  printf("PTY %s\n", path);
  close(slave);
  fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
  fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

  uint32_t flags = 0;  // no console echo; no host sleeps when the sketch polls an empty UART
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_uart_xoff, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_uart_xon, NULL);
  adc_in = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
  for (int ch = 0; ch < 8; ch++) avr_raise_irq(adc_in + ch, 0);
  set_adc(3, adc_counts);
  if (eeprom_id >= 0) {
    uint8_t ee[2] = {(uint8_t)eeprom_id, EEPROM_MAGIC};
    avr_eeprom_desc_t d = {.ee = ee, .offset = 0, .size = 2};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d);
  }


  reset_mcu("power");
  wall0_ns = now_ns();
  for (;;) {
    avr_cycle_count_t end = avr->cycle + SLICE_CYCLES;
    while (avr->cycle < end) {
      int was = avr->state, state = avr_run(avr);
      if (state == cpu_Done || state == cpu_Crashed) {
        printf("CRASH cycle=%llu pc=0x%04x state=%d\n", (unsigned long long)avr->cycle, avr->pc, state);
        return 3;
      }
      // An idle MCU jumps to its next interrupt: look at the pins as it falls asleep, so a
      // change is stamped with the cycle it happened in, not up to a timer tick later.
      if (state == cpu_Sleeping && was != cpu_Sleeping) report_pins();
    }
    report_pins();
    feed_uart();
    if (slave_open) flush_tx();
    int64_t ahead = sim_ns() - (now_ns() - wall0_ns);
    if (-ahead > lag_max_ns) lag_max_ns = -ahead;
    if (-ahead > MAX_LAG_NS) {  // e.g. the process was stopped: do not burst through a second
      sim_offset_ns += -ahead;
      slips++;
    }
    bool go_on = host_io(0);
    // Ahead of the wall clock: wait, but wake for host bytes and commands.
    while (go_on && (ahead = sim_ns() - (now_ns() - wall0_ns)) > 0) go_on = host_io(ahead);
    if (!go_on) break;
  }
  printf("BYE cycle=%llu\n", (unsigned long long)avr->cycle);
  return 0;
}
