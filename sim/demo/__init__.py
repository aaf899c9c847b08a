"""The simulated flight loop of `rotorloc demo`: world clock, mock FC, microphones."""
