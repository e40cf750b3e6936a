"""The paper's Table 1 protocol (section 5.1): every method on the same evaluation seeds, reported side by side."""
