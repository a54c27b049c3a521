# pll-codegen: the two set-up commands are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: venv demo test test-fast toolchain clean help

help:
	@echo "make demo       set up .venv, run the paper's scenarios, write $(OUT)/summary.md and plots"
	@echo "make test       set up .venv and the toolchain, run the whole test suite"
	@echo "make test-fast  the suite without the tests marked slow"

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,pil,svd]'
	touch $(STAMP)

venv: $(STAMP)

toolchain:
	@tools/ensure_toolchain.sh

demo: $(STAMP) toolchain
	$(BIN)/pll-codegen demo --out $(OUT)

# -n auto: one pytest worker per core (pytest-xdist; CI has two)
test: $(STAMP) toolchain
	$(BIN)/python -m pytest -q -n auto

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n auto -m "not slow"

clean:
	rm -rf $(OUT) build dist *.egg-info host_sim/_build firmware_stm32f407/build

# --- firmware -------------------------------------------------------------------------
.PHONY: generate firmware flash flash-openocd

generate: $(STAMP)
	$(BIN)/pll-codegen generate --out firmware_stm32f407/generated

firmware: generate toolchain
	$(MAKE) -C firmware_stm32f407 GENERATED_DIR=generated BUILD=build

flash: firmware
	$(MAKE) -C firmware_stm32f407 GENERATED_DIR=generated BUILD=build flash

flash-openocd: firmware
	$(MAKE) -C firmware_stm32f407 GENERATED_DIR=generated BUILD=build flash-openocd
