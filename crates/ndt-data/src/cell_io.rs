//! NDT cell files: the official N x 12 float64 format and our own format with point counts.
