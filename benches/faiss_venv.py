"""The faiss venv of the side-by-side bench scripts (`faiss_search.py`, `approximate_faiss.py`):
`ensure_faiss()` imports faiss or re-runs the calling script in /tmp/ndt-faiss-venv, creating it
(faiss-cpu, numpy from pip) when missing."""
import os
import subprocess
import sys

VENV = "/tmp/ndt-faiss-venv"


def ensure_faiss():
    """Imports faiss, re-running this script in the documented venv (created if missing)."""
    try:
        import faiss  # noqa: F401
        return
    except ImportError:
        pass
    py = os.path.join(VENV, "bin", "python")
    if os.path.realpath(sys.prefix) == os.path.realpath(VENV):
        sys.exit(f"faiss is not installed in {VENV}: run {VENV}/bin/pip install faiss-cpu numpy")
    if not os.path.exists(py):
        print(f"creating {VENV} (faiss-cpu, numpy)", file=sys.stderr)
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([os.path.join(VENV, "bin", "pip"), "install", "-q", "faiss-cpu", "numpy"])
    os.execv(py, [py] + sys.argv)
