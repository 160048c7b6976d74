"""Dataset presets for ``vis-annotate run --dataset NAME`` (one TOML file per dataset)."""
