"""Spectral (Fourier-Mellin) registration of two grey frames, with a calibrated covariance.

Pure numpy, scipy and OpenCV: no Zenoh, no files. The stages, one module each
(docs/registration.md walks through them):

- ``frame``: preparation, once per frame (band-pass, spectra, pyramid);
- ``spectral``: FFT geometry, windows, log-polar resampling, correlation peaks;
- ``search``: rotation and scale from the log-polar spectra, translation by phase
  correlation, the guided and exhaustive starts;
- ``warp``: the overlap box, the warp and the gradients the polish needs;
- ``refine``: the Gauss-Newton polish and the figures its covariance comes from;
- ``calibration``: the measured constants (each names the script that derives it);
- ``pair``: ``register``, the public entry, its sign convention, trust gates and covariance.
"""

from uwmap.robot_agent.registration.frame import (
    PreparedFrame,
    RegistrationInputError,
    prepare_frame,
)
from uwmap.robot_agent.registration.pair import Guess, Registration, register

__all__ = [
    "Guess",
    "PreparedFrame",
    "Registration",
    "RegistrationInputError",
    "prepare_frame",
    "register",
]
