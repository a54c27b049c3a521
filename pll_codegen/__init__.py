"""pll-codegen: adaptive PLL for a grid-following VSC, from a float model to STM32F407 C."""
__version__ = "0.1.0"
