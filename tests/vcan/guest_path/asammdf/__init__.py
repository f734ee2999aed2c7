"""Not asammdf: tests/vcan_guest.py puts this folder first on the qemu guest's PYTHONPATH.

python-can imports asammdf (and with it pandas and sympy) at `import can` when it is installed,
for its MF4 log format; in the emulated guest that costs about 40 s in every process. The vcan
tests log BLF, so there python-can is left without MF4 support, as where asammdf is missing.
"""

raise ImportError("asammdf is kept out of the vcan guest (tests/vcan/guest_path); the vcan tests log BLF")
