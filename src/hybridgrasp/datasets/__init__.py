"""Datasets built from MCAP logs: the log reader, GGCNN sets and H-PG batches."""
