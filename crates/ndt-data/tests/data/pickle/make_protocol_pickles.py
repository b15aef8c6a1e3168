"""Writes the pickles of every protocol 0-5 read by `every_protocol_*` in
crates/ndt-data/tests/pickle.rs, with the standard library only.

Run from this folder: python3 make_protocol_pickles.py
For each protocol P it writes into `protocols/`:
- `value_pP.pickle`: `OBJ` of make_pickles.py (mirrored by `python_fixture()` in the test);
- `evaluation_database_pP.pickle`, `evaluation_query_pP.pickle`, `training_queries_pP.pickle`:
  the sets of check_our_pickles.py (mirrored by `ours_eval_sets()` / `ours_training_queries()`),
  in the layout of the official benchmark pickles.
Then it loads every file back with Python's `pickle.load` and checks it equals what was dumped.
"""
import os
import pickle

from make_pickles import OBJ


def place(run, stamp, northing, easting):
    return {"query": f"oxford/{run}/pointcloud_20m/{stamp}.bin", "northing": northing,
            "easting": easting}


A0 = place("run_a", 1400000000000001, 5735712.0625, 620084.5)
A1 = place("run_a", 1400000000000002, 5735720.1, 620090.25)
B0 = place("run_b", 1400000000000003, 5735712.5, 620084.75)
B1 = place("run_b", 1400000000000004, 5735800.0, 620184.125)
DATABASE = [{0: A0, 1: A1}, {0: B0, 1: B1}]
QUERY = [{0: {**A0, 1: [0]}, 1: {**A1, 1: []}}, {0: {**B0, 0: [1, 0]}}]


def row(i):
    return {"query": f"oxford/run_a/pointcloud_20m/{1400000000000001 + i}.bin",
            "positives": [(i + 1) % 3], "negatives": [j for j in range(3) if j != i]}


TRAINING = {i: row(i) for i in range(3)}
FILES = {"value": OBJ, "evaluation_database": DATABASE, "evaluation_query": QUERY,
         "training_queries": TRAINING}


def main():
    os.makedirs("protocols", exist_ok=True)
    for proto in range(6):
        for name, obj in FILES.items():
            path = f"protocols/{name}_p{proto}.pickle"
            with open(path, "wb") as f:
                pickle.dump(obj, f, protocol=proto)
            with open(path, "rb") as f:
                assert pickle.load(f) == obj, path
    print(f"ok: wrote and reloaded {6 * len(FILES)} pickles in protocols/")


if __name__ == "__main__":
    main()
