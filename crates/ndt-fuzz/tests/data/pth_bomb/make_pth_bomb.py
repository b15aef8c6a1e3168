"""Makes `memo_bomb_30.pth.tar`: a `torch.save`-style zip (stored entries `archive/data.pkl`,
`archive/version`) whose protocol-2 `data.pkl` is `{'epoch': 0, 'state_dict': {}, 'bomb': L30}`
with L0 = [] and L(k+1) = [Lk, Lk]: 30 levels of memo-shared lists, a few hundred bytes.

Python's pickle accepts it (the memo shares each list, so loading takes microseconds and no
memory); a reader that copies an object at every memo reference builds 2^31 lists. The script
checks both that `pickle.loads` reads it back with the sharing intact and that `zipfile` lists the
entries. Usage: python3 make_pth_bomb.py [LEVELS] [OUT] (defaults 30, memo_bomb_30.pth.tar).
"""

import io
import pickle
import sys
import zipfile


def bomb(levels):
    lst = []
    for _ in range(levels):
        lst = [lst, lst]
    return lst


def main():
    levels = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    out = sys.argv[2] if len(sys.argv) > 2 else f"memo_bomb_{levels}.pth.tar"
    obj = {"epoch": 0, "state_dict": {}, "bomb": bomb(levels)}
    data = pickle.dumps(obj, protocol=2)
    back = pickle.loads(data)
    node = back["bomb"]
    for _ in range(levels):
        assert node[0] is node[1], "the memo must share the two references"
        node = node[0]
    assert node == []
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        # A fixed date: the same bytes on every run.
        for name, content in [("archive/data.pkl", data), ("archive/version", b"3\n")]:
            z.writestr(zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0)), content)
    with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as z:
        assert z.namelist() == ["archive/data.pkl", "archive/version"]
        assert pickle.loads(z.read("archive/data.pkl"))["epoch"] == 0
    with open(out, "wb") as f:
        f.write(buf.getvalue())
    print(f"{out}: {len(buf.getvalue())} bytes, data.pkl {len(data)} bytes, Python's pickle reads it")


if __name__ == "__main__":
    main()
