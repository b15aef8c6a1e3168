"""Checks with Python's own `pickle.load` the pickles our writer made (`ours_*.pickle`, the
fixtures of `our_writer_gives_the_python_checked_fixtures` in crates/ndt-data/tests/pickle.rs).

The expected values are written here by hand from the sets the test builds (not read from our
code); `ours_value.pickle` must equal `OBJ` of make_pickles.py. Checks values, types (floats
stay floats, ints stay ints) and dict key order.

Run from this folder with the standard library only: python3 check_our_pickles.py
"""
import pickle

from make_pickles import OBJ


def load(name):
    with open(name, "rb") as f:
        return pickle.load(f)


def place(run, stamp, northing, easting):
    return {"query": f"oxford/{run}/pointcloud_20m/{stamp}.bin", "northing": northing,
            "easting": easting}


def same(got, want, where):
    """Equal, and of the same types all the way down (1.0 == 1 would hide an int/float slip)."""
    assert type(got) is type(want), f"{where}: {type(got).__name__} vs {type(want).__name__}"
    if isinstance(want, dict):
        assert list(got) == list(want), f"{where}: keys {list(got)} vs {list(want)}"
        for k in want:
            same(got[k], want[k], f"{where}[{k!r}]")
    elif isinstance(want, (list, tuple)):
        assert len(got) == len(want), f"{where}: length {len(got)} vs {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            same(g, w, f"{where}[{i}]")
    else:
        assert got == want, f"{where}: {got!r} vs {want!r}"


def main():
    value = load("ours_value.pickle")
    # Our writer has no memo of shared objects (a Value tree has no identity): "shared" comes
    # back as two equal lists, which is all the official pickles need.
    same(value, OBJ, "ours_value")

    a0 = place("run_a", 1400000000000001, 5735712.0625, 620084.5)
    a1 = place("run_a", 1400000000000002, 5735720.1, 620090.25)
    b0 = place("run_b", 1400000000000003, 5735712.5, 620084.75)
    b1 = place("run_b", 1400000000000004, 5735800.0, 620184.125)
    same(load("ours_evaluation_database.pickle"), [{0: a0, 1: a1}, {0: b0, 1: b1}],
         "database")
    same(load("ours_evaluation_query.pickle"),
         [{0: {**a0, 1: [0]}, 1: {**a1, 1: []}}, {0: {**b0, 0: [1, 0]}}], "query")

    def row(i):
        return {"query": f"oxford/run_a/pointcloud_20m/{1400000000000001 + i}.bin",
                "positives": [(i + 1) % 3], "negatives": [j for j in range(3) if j != i]}

    same(load("ours_training_queries.pickle"), {i: row(i) for i in range(3)}, "training")
    print("ok: Python's pickle.load reads our 4 pickles with the expected values")


if __name__ == "__main__":
    main()
