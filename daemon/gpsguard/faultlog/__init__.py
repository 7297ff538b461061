"""The fault log engineers replay: JSON-lines records, rotated by size, and freeze frames.

One module per job: ``records`` (what a line is), ``writer`` (``FaultLog``, appending and
rotating), ``reader`` (reading the files back, grouping by event), ``freeze``
(``FreezeFrame``, raw CAN and NMEA around each onset), ``files`` (the file primitives both
writers use). The names below are the package's API; the schema is in docs/fault-log.md.
"""

from gpsguard.faultlog.files import DIR_MODE, FILE_MODE, make_dir, write_all
from gpsguard.faultlog.freeze import FREEZE_DIR, FreezeFrame, clean_nmea
from gpsguard.faultlog.reader import Event, LogContents, freeze_files, group_events, log_files, read_log
from gpsguard.faultlog.records import can_mapping, encode_record, file_identity, new_event_id, utc_iso
from gpsguard.faultlog.writer import LOG_NAME, SETTLE_S, FaultLog

__all__ = ["DIR_MODE", "FILE_MODE", "FREEZE_DIR", "LOG_NAME", "SETTLE_S", "Event", "FaultLog",
           "FreezeFrame", "LogContents", "can_mapping", "clean_nmea", "encode_record", "freeze_files",
           "file_identity", "group_events", "log_files", "make_dir", "new_event_id", "read_log",
           "utc_iso", "write_all"]
