"""Scenarios: the TOML schema as frozen dataclasses that validate themselves, their value
rules, size limits and which engine accepts which scenario."""
