//! The synthetic city benchmark in the Oxford layout.
