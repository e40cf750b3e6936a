"""Training: GGCNN (supervised), H-PG and Vanilla-PG (online policy gradient)."""
