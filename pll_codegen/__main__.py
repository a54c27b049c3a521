"""``python -m pll_codegen`` is the ``pll-codegen`` command."""
import sys

from .cli import main

sys.exit(main())
