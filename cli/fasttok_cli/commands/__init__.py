"""One module per ``fasttok`` subcommand; each exposes ``register(app)``."""
