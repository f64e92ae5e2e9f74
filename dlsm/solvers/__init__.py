"""DLSM solvers: explicit (dynamic and damped quasi-static)."""
