"""Probes: one-off measurements whose finding a study page quotes (see studies/README.md)."""
