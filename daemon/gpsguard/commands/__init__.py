"""One module per ``gpsguard`` subcommand of the runtime package (no offline-tool imports)."""
