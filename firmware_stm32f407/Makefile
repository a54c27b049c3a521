# Firmware for the STM32F407VG: hand-written sources in src/, the generated controller and
# board constants in $(GENERATED_DIR) (filled by `pll-codegen generate`).
#
#   make                 build build/firmware.{elf,bin,hex,map} and print the size
#   make GENERATED_DIR=/path/to/generated
#   make flash           st-flash
#   make flash-openocd   OpenOCD with an ST-LINK

GENERATED_DIR ?= generated
BUILD         ?= build
CROSS         ?= arm-none-eabi-

CC      := $(CROSS)gcc
OBJCOPY := $(CROSS)objcopy
SIZE    := $(CROSS)size

ARCH    := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
CFLAGS  := $(ARCH) -std=gnu11 -O2 -g -Wall -Wextra -Werror \
           -ffunction-sections -fdata-sections -fstack-usage \
           -Iinclude -Iruntime -I$(GENERATED_DIR) -MMD -MP
# The generated controller (the control ISR's work) at -O3: about 2 % fewer instructions per
# ISR than -O2 in PIL (fewer spills) for about 0.4 kB more flash; -Os costs 20 % more.
GEN_OPT ?= -O3
LDFLAGS := $(ARCH) -T stm32f407vg.ld -nostartfiles --specs=nano.specs --specs=nosys.specs \
           -Wl,--gc-sections -Wl,-Map=$(BUILD)/firmware.map
LDLIBS  := -lm

# control.c (the ISR shell) without -fdata-sections: its variables share a section, so
# GCC's section anchors reach them all from one base address (fewer literal loads per ISR).
$(BUILD)/src/control.o: CFLAGS += -fno-data-sections

SRCS     := $(wildcard src/*.c)
GEN_SRCS := $(wildcard $(GENERATED_DIR)/*.c)
OBJS     := $(SRCS:src/%.c=$(BUILD)/src/%.o) $(GEN_SRCS:$(GENERATED_DIR)/%.c=$(BUILD)/gen/%.o)
ELF      := $(BUILD)/firmware.elf

.PHONY: all clean size flash flash-openocd

all: $(ELF) $(BUILD)/firmware.bin $(BUILD)/firmware.hex size

$(BUILD)/src/%.o: src/%.c | $(GENERATED_DIR)/board_config.h
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/gen/%.o: $(GENERATED_DIR)/%.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(GEN_OPT) -c $< -o $@

$(ELF): $(OBJS) stm32f407vg.ld
	$(CC) $(LDFLAGS) $(OBJS) $(LDLIBS) -o $@

$(BUILD)/firmware.bin: $(ELF)
	$(OBJCOPY) -O binary $< $@

$(BUILD)/firmware.hex: $(ELF)
	$(OBJCOPY) -O ihex $< $@

$(GENERATED_DIR)/board_config.h:
	@echo "missing $@: run 'pll-codegen generate' (or set GENERATED_DIR)" >&2
	@false

size: $(ELF)
	$(SIZE) -A -d $< | grep -E '^(section|\.isr_vector|\.text|\.data|\.bss|\.ccmbss|Total)'
	$(SIZE) $<

flash: $(BUILD)/firmware.bin
	st-flash write $(BUILD)/firmware.bin 0x8000000

flash-openocd: $(ELF)
	openocd -f interface/stlink.cfg -f target/stm32f4x.cfg -c "program $(ELF) verify reset exit"

clean:
	rm -rf $(BUILD)

-include $(OBJS:.o=.d)
