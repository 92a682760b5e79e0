"""Constants of the registration that were measured, not chosen.

Each one names the script that derived it; re-run that script after changing the method.
"""

# Monte-Carlo factors on the standard deviations of the Gauss-Newton covariance
# (area * sigma^2 H^-1, see refine.py), over (dx, dy, rotation, log-scale):
# cov = D @ cov_raw @ D with D = diag(COVARIANCE_STD_SCALE). The raw one gets the shape right
# but not the size per parameter (interpolation and blur differences are not white noise).
# Derived by bench/calibrate_registration.py: per-parameter RMS of error / raw sigma over its
# correct pairs (x and y pooled), then one common factor so that the clean and the JPEG mean
# NEES / 4 lie the same factor either side of 1 (0.52 and 1.93 here, 0.70-0.91 and 1.90-2.23
# on the benchmark: the raw covariance grows less with JPEG noise than the errors do).
COVARIANCE_STD_SCALE = (0.212, 0.212, 0.199, 0.226)

# Trust gate: a match is trusted only if the aligned overlap correlates at least this well.
MIN_NCC = 0.73  # bench/calibrate_registration.py: 99.9th pct of non-overlapping pairs + 0.15
