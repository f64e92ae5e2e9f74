"""DC-DLSM: the distinct lattice spring model with the Duncan-Chang model fitted from triaxial curves.

Sign convention: the material layer (``dlsm.material``) works in geomechanics signs (compression
positive, kPa); the solvers work in SI and mechanics signs (tension positive, Pa). The conversion
happens in one place, ``dlsm.material.duncan_chang`` (see ``to_material_kpa``).
"""

__version__ = "0.1.0"
