"""Offline tools for gpsguard: HDD files, synthetic drives, attacks, training, evaluation."""
