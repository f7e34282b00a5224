"""``python -m ps_jax.cli``: the same as ``ps-jax``."""
import sys

from .main import main

sys.exit(main())
