"""Hand-written STM32F407 firmware sources, shipped with the package as pll_codegen.firmware (this file only marks the folder as package data for Python)."""
