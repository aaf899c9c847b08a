"""Physics-based localization: the likelihood, the Cramér–Rao bound, and their uses."""
