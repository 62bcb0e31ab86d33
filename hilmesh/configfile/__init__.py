"""Reading config files: one set of value checks (check) for every TOML reader."""
