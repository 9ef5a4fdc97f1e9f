"""The console commands (``catheter-*``, declared in pyproject.toml): each module's
``main()`` parses its arguments and runs one job. Repository-only scripts and benchmarks
stay in ``tools/``."""
