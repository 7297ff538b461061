"""The daemon's runtime: live inputs → the detection core → CAN frames and the fault log."""
