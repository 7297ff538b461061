"""One module per ``gpsguard`` subcommand of the offline tools."""
