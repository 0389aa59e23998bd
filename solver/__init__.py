"""Pure model code: the PRBM of multiple inline interacting cantilevers and a high-fidelity reference.

No I/O here. Units: mm, N, N*mm^2; angles in radians inside the code.
"""
