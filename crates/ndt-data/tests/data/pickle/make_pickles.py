"""Writes the pickle fixtures of crates/ndt-data/tests/pickle.rs with the standard library only.

Run from this folder: python3 make_pickles.py
The object below (`OBJ`) is mirrored by `python_fixture()` in the test; `check_our_pickles.py`
imports it to check the copy our writer made (`ours_value.pickle`).
"""
import pickle

shared = [1, 2]
OBJ = {
    0: {"query": "oxford/run0/pointcloud_20m/1.bin", "northing": 5735712.0625, "easting": -620084.5},
    1: [0, 255, 256, 65535, 65536, -1, -2**31, 2**31, 2**62, -2**63, 2**63 - 1],
    "text": "é" * 300,
    "bytes": b"\x00\x01" * 200,
    "tuple": (None, True, False, 1.5),
    "shared": [shared, shared],
    2: 1e300,
}
if __name__ == "__main__":
    for proto in (2, 4, 5):
        with open(f"python_p{proto}.pickle", "wb") as f:
            pickle.dump(OBJ, f, protocol=proto)
