//! A minimal Python pickle reader and writer (dicts, lists, ints, floats, strings, numpy.float64 scalars).
