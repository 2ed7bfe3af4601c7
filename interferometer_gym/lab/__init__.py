"""The lab loop: estimation sessions on a real device (:class:`LabSession`), their logs, a server for lab
control software in any language and its Python client (docs/lab.md, docs/design.md §15)."""

from .session import (
    DEFAULT_AGENT_FACTORY,
    FILE_REFERENCES,
    LOG_FORMAT,
    REFERENCES,
    LabDevice,
    LabSession,
    LogMismatchError,
    read_log,
    replay,
)

__all__ = ["DEFAULT_AGENT_FACTORY", "FILE_REFERENCES", "LOG_FORMAT", "REFERENCES", "LabDevice", "LabSession",
           "LogMismatchError", "read_log", "replay"]
