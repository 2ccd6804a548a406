"""Named unit conversions and physical constants (SI inside navbench; these live only at the edges)."""

import math

DEG = math.pi / 180.0  #: one degree in radians
DEG_PER_S = DEG  #: one deg/s in rad/s
G0 = 9.80665  #: standard gravity, m/s^2 — the unit "g" of accelerometer specifications
MG = 1e-3 * G0  #: one milli-g in m/s^2
GAUSS = 1e-4  #: one gauss in tesla
MICROGAUSS = 1e-6 * GAUSS  #: one µGauss in tesla (= 0.1 nT)
NANOTESLA = 1e-9  #: one nT in tesla
KNOT = 1852.0 / 3600.0  #: one knot in m/s
RPM = 2.0 * math.pi / 60.0  #: one revolution per minute in rad/s

#: Local gravity magnitude used by the flat-earth mechanisation (DESIGN.md: Lisbon, ≈ 9.8006 m/s^2).
GRAVITY_LISBON = 9.8006
#: Earth magnetic field at Lisbon, IGRF epoch 2013, NED, tesla (DESIGN.md reference numbers).
MAG_FIELD_LISBON_E = (26351e-9, -1394e-9, 34908e-9)
