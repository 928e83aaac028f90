//! Mimic workbench library.
