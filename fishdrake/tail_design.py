"""The built tail's design figures (thesis Table 4.1, Table 3.1, §4.1).

SI units throughout. These are the defaults the URDF writer, the species presets and
the link-length studies share.
"""

# Table 4.1: the built links.
DEFAULT_LINK_LENGTHS_M = (0.10752, 0.07756, 0.06746)
TAIL_LENGTH_M = sum(DEFAULT_LINK_LENGTHS_M)  # 252.54 mm
# §3.1.2: the tail starts at the middle of the body, so the body is twice the tail.
BODY_LENGTH_M = 2.0 * TAIL_LENGTH_M
DEFAULT_TAIL_START_M = BODY_LENGTH_M / 2.0

# Table 3.1: the optimized lengths reported before building (cm in the thesis).
THESIS_OPTIMIZED_LENGTHS_M = (0.135, 0.0972, 0.0877)

CAUDAL_FIN_WIDTH_M = 0.1886  # Table 4.1
TOTAL_MASS_KG = 1.1876  # Table 4.1
PRINT_DENSITY_KG_M3 = 1020.0  # Visijet M3 Crystal, 1.02 g/cm³ (§4.1)

# The XM430-W350-T is 28.5 × 46.5 × 34 mm: no link can be shorter than the servo.
MIN_LINK_LENGTH_M = 0.0465
