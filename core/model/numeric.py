"""Numerical constants every stage shares."""

#: A positive number below every physical quantity of a bake: the floor of divisors (a patch's
#: area, a light's luminance, a count) that may be 0, where the quotient is then 0 or unused
TINY = 1e-300
