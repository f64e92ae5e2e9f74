"""Bond state codes (the int8 values of ``State.bond_state``)."""

BOND_INACTIVE = 0  # a particle of the bond is not placed yet (staged construction)
BOND_ACTIVE = 1
BOND_BROKEN = 2  # broken for good (Eq. 11: u_n >= u_n*)
