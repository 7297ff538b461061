"""gpsguard: GPS spoofing detection checked against the vehicle's own speed and yaw rate.

Importing this package loads numpy only; torch and matplotlib belong to ``gpsguard_tools``.
"""

__version__ = "0.1.0"
