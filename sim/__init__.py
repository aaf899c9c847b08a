"""The physics and the simulated world: forward model, rooms, sources, modulation, mock FC."""
