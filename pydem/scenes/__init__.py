"""Built-in scenes (TOML). `pydem run` with no scene runs `settle`."""
