"""Agent processes of the emulator: ``python -m agents`` (see agents.__main__)."""
