"""The paper's neural localizer (§IV-A) trained jointly with the rotor phase plan (§VI)."""
