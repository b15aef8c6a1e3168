"""Writes `overflow_shape.bin`: a version-1 `.npy` whose shape (2^32, 2^32, 3) has more than 2^64
elements (npyz multiplied it unchecked: a panic in debug builds). The short form of what
`cargo xtask fuzz --parser npy-cloud` found in the debug short run."""

header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296, 3), }"
header = header + b" " * (118 - len(header) - 1) + b"\n"
data = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + bytes(480)
with open("overflow_shape.bin", "wb") as f:
    f.write(data)
