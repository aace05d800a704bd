//! Multibody dynamics (being written).
