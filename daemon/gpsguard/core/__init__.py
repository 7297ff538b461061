"""The pure detection core: numbers in, numbers out. No I/O, no threads, no clock reads."""
