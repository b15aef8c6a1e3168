"""Writes the "pickle bomb" fixtures of crates/ndt-data/tests/pickle_bombs.rs with the standard
library only: small pickles of objects shared through the memo, which Python loads as a few
objects but a reader that copies a shared object at every reference expands to gigabytes.

Run from this folder: python3 make_bombs.py
Each file is loaded back with Python's own `pickle.load`, which must accept it and see the
sharing (`x[0] is x[1]`); the script prints the size of each file and of its expanded tree.
"""
import os
import pickle


def doubling(leaf, levels, make):
    """`levels` containers, each holding two references to the previous one."""
    x = leaf
    for _ in range(levels):
        x = make(x)
    return x


def self_list():
    x = []
    x.append(x)
    x.append(x)
    return x


BOMBS = {
    # The one of the issue: 25 levels of lists of two references to the previous list.
    "lists_25_p4": (doubling([], 25, lambda x: [x, x]), 4),
    # 60 levels (2^60 leaves), about 1 KB.
    "lists_60_p4": (doubling([], 60, lambda x: [x, x]), 4),
    "lists_30_p0": (doubling([], 30, lambda x: [x, x]), 0),
    "lists_30_p1": (doubling([], 30, lambda x: [x, x]), 1),
    "tuples_40_p2": (doubling((), 40, lambda x: (x, x)), 2),
    "dicts_40_p5": (doubling({}, 40, lambda x: {"a": x, "b": x}), 5),
    # A 1000-character string at the bottom: 2^20 copies are 1 GB of text.
    "strings_20_p4": (doubling("x" * 1000, 20, lambda x: [x, x]), 4),
    # A list that holds itself twice: a reader limited only by depth does 2^depth work.
    "self_list_p4": (self_list(), 4),
}


def leaves(x, seen_depth=0):
    """Leaves of the expanded tree, computed through the sharing (never expanded)."""
    if isinstance(x, (list, tuple)) and x and seen_depth < 70:
        return 2 * leaves(x[0], seen_depth + 1)
    if isinstance(x, dict) and x and seen_depth < 70:
        return 2 * leaves(x["a"], seen_depth + 1)
    return 1


def main():
    os.makedirs("bombs", exist_ok=True)
    for name, (obj, proto) in BOMBS.items():
        path = f"bombs/{name}.pickle"
        with open(path, "wb") as f:
            pickle.dump(obj, f, protocol=proto)
        with open(path, "rb") as f:
            back = pickle.load(f)
        first, second = (back["a"], back["b"]) if isinstance(back, dict) else (back[0], back[1])
        assert first is second, f"{path}: Python should load one shared object"
        print(f"{path}: {os.path.getsize(path)} bytes, {leaves(back)} leaves expanded")


if __name__ == "__main__":
    main()
