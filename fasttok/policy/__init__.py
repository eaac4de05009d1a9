"""The ``policy`` extra: JAX code for training and deploying autoregressive policies on FAST tokens.

Install with ``pip install 'fasttok[policy]'``. This package imports nothing
heavy at import time; each submodule imports JAX itself and raises
:class:`fasttok.errors.MissingExtraError` when it is missing:

* :mod:`fasttok.policy.constraints_jax`: jit-able decoding masks over the
  tables of :mod:`fasttok.constraints`.
"""
