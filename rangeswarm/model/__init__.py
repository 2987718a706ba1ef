"""The model: the pure laws (control, delivery, energy), send schedules, range policies,
fault draws, the spatial index and the real-time timing model. numpy only; imports nothing
else of the project."""
