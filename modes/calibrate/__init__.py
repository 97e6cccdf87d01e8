"""The calibration routine the legs play (the fit is the companion's: :mod:`companion.calibration`)."""
