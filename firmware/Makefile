# koopjax_pa for the Programmable-Air board's Arduino Nano (ATmega328P, 16 MHz), built from
# Debian packages only (gcc-avr, avr-libc, arduino-core-avr; firmware/ci_setup.sh installs
# them), and the simavr test harness that runs it (simavr, libsimavr-dev, libelf-dev).
#
#   make -C firmware            # ELF + HEX + size check      -> firmware/build/avr/
#   make -C firmware sim        # harness                     -> firmware/build/sim/kjpa_sim
#   make -C firmware BUILD=/tmp/kjpa all sim
#
# The size check fails the build when flash (32 KiB less the 2 KiB bootloader) or static
# SRAM (2 KiB, less STACK_RESERVE for the stack) is exceeded.

ARDUINO_AVR ?= /usr/share/arduino/hardware/arduino/avr
BUILD ?= build
MCU := atmega328p
F_CPU := 16000000L
FLASH_MAX := 30720
SRAM_MAX := 2048
STACK_RESERVE ?= 256

HERE := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
OUT := $(abspath $(BUILD))/avr
SIMOUT := $(abspath $(BUILD))/sim
CORE := $(ARDUINO_AVR)/cores/arduino
VARIANT := $(ARDUINO_AVR)/variants/eightanaloginputs

CC := avr-gcc
CXX := avr-g++
AR := avr-gcc-ar
DEFS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_NANO -DARDUINO_ARCH_AVR
INCS := -I$(CORE) -I$(VARIANT) -I$(ARDUINO_AVR)/libraries/EEPROM/src -I$(HERE)/board
CFLAGS := -Os -g -std=gnu11 -ffunction-sections -fdata-sections -flto -fno-fat-lto-objects $(DEFS) $(INCS)
CXXFLAGS := -Os -g -std=gnu++11 -fpermissive -fno-exceptions -ffunction-sections -fdata-sections \
  -fno-threadsafe-statics -flto $(DEFS) $(INCS)
# The core is Arduino's code, built as the Arduino IDE builds it; our code builds with -Werror.
OWN_FLAGS := -Wall -Wextra -Werror
# Debian's core (1.8.x) expects a newer avr-gcc than Debian's 5.4, whose <float.h> does not
# define DECIMAL_DIG in C++ (WString.cpp uses it).
CORE_FIXES := -DDECIMAL_DIG=__DECIMAL_DIG__
LDFLAGS := -Os -g -flto -fuse-linker-plugin -Wl,--gc-sections -mmcu=$(MCU)

CORE_C := $(wildcard $(CORE)/*.c)
CORE_CXX := $(wildcard $(CORE)/*.cpp)
CORE_S := $(wildcard $(CORE)/*.S)
CORE_OBJ := $(patsubst $(CORE)/%,$(OUT)/core/%.o,$(CORE_C) $(CORE_CXX) $(CORE_S))

SKETCH ?= $(HERE)/koopjax_pa/koopjax_pa.ino
ELF := $(OUT)/koopjax_pa.elf

.PHONY: all sim size clean
all: $(OUT)/koopjax_pa.hex size

$(OUT)/core/%.c.o: $(CORE)/%.c
	@mkdir -p $(@D)
	$(CC) -c $(CFLAGS) -w $< -o $@
$(OUT)/core/%.cpp.o: $(CORE)/%.cpp
	@mkdir -p $(@D)
	$(CXX) -c $(CXXFLAGS) $(CORE_FIXES) -w $< -o $@
$(OUT)/core/%.S.o: $(CORE)/%.S
	@mkdir -p $(@D)
	$(CC) -c -g -x assembler-with-cpp -flto $(DEFS) $(INCS) $< -o $@
$(OUT)/core.a: $(CORE_OBJ)
	rm -f $@
	$(AR) rcs $@ $^

$(OUT)/sketch.o: $(SKETCH) $(HERE)/board/programmable_air.h
	@mkdir -p $(@D)
	$(CXX) -c $(CXXFLAGS) $(OWN_FLAGS) -include Arduino.h -x c++ $< -o $@
$(OUT)/board.o: $(HERE)/board/programmable_air.cpp $(HERE)/board/programmable_air.h
	@mkdir -p $(@D)
	$(CXX) -c $(CXXFLAGS) $(OWN_FLAGS) $< -o $@

$(ELF): $(OUT)/sketch.o $(OUT)/board.o $(OUT)/core.a
	$(CC) $(LDFLAGS) -o $@ $(OUT)/sketch.o $(OUT)/board.o $(OUT)/core.a -lm

$(OUT)/koopjax_pa.hex: $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

# Flash = .text + .data (initial values live in flash); static SRAM = .data + .bss + .noinit.
size: $(ELF)
	@avr-size -A $(ELF) | awk -v fmax=$(FLASH_MAX) -v smax=$(SRAM_MAX) -v reserve=$(STACK_RESERVE) '\
	  $$1 == ".text" { t = $$2 } $$1 == ".data" { d = $$2 } $$1 == ".bss" { b = $$2 } $$1 == ".noinit" { n = $$2 } \
	  END { flash = t + d; sram = d + b + n; \
	    printf "koopjax_pa (atmega328p): flash %d / %d B (%.1f %%), static SRAM %d / %d B (%.1f %%), %d B left for the stack\n", \
	      flash, fmax, 100 * flash / fmax, sram, smax, 100 * sram / smax, smax - sram; \
	    if (flash > fmax) { print "error: flash budget exceeded" > "/dev/stderr"; exit 1 } \
	    if (sram + reserve > smax) { printf "error: static SRAM leaves less than %d B of stack\n", reserve > "/dev/stderr"; exit 1 } }'

# --- the simavr harness (GPL-3.0-or-later, as simavr; a test tool, not part of koopjax) ---
SIM_CFLAGS := -O2 -g -Wall -Wextra -Werror $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIM_LIBS := -lsimavr -lelf -lpthread -lutil

sim: $(SIMOUT)/kjpa_sim
$(SIMOUT)/kjpa_sim: $(HERE)/sim/kjpa_sim.c
	@mkdir -p $(@D)
	cc $(SIM_CFLAGS) $< -o $@ $(SIM_LIBS)

clean:
	rm -rf $(OUT) $(SIMOUT)
