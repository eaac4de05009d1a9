"""fasttok: FAST action tokens for real-time autoregressive robot policies.

The numpy core (tokenizer, horizons, normalization, constraint tables, readers,
stats) imports neither JAX nor MuJoCo. ``fasttok.policy`` (JAX) and
``fasttok.sim`` (MuJoCo) are optional extras.
"""

from fasttok.errors import FasttokError

__version__ = "0.1.0"

__all__ = ["FasttokError", "__version__"]
