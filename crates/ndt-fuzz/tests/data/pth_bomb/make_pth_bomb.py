"""Makes `memo_bomb_30.pth.tar`: a `torch.save`-style zip (stored entries `archive/data.pkl`,
`archive/version`) whose protocol-2 `data.pkl` is `{'epoch': 0, 'state_dict': {}, 'bomb': T30}`
with T0 = () and T(k+1) = (Tk, Tk): 30 levels of memo-shared tuples, a few hundred bytes.

Python's pickle accepts it (the memo shares each tuple, so loading takes microseconds and no
memory); a reader that copies an object at every memo reference builds 2^31 tuples. Tuples, not
lists: candle memoizes a list while it is still empty (its later appends do not reach the memo
copy), but a tuple is complete when memoized, so candle copies the whole tree at every `BINGET`.
The script checks that `pickle.loads` reads it back with the sharing intact and that `zipfile`
lists the entries. Usage: python3 make_pth_bomb.py [LEVELS] [OUT] (defaults 30,
memo_bomb_30.pth.tar).
"""

import io
import pickle
import sys
import zipfile


def bomb(levels):
    t = ()
    for _ in range(levels):
        t = (t, t)
    return t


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
    assert node == ()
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
