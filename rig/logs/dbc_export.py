"""Export a log's frames decoded with a DBC to CSV.

One row per frame: ``rx_ns``, ``tx_ns`` (ns), ``sender``, ``id`` (hex), ``message`` (the
DBC's name, empty for an ID it lacks), ``data`` (hex), then one column ``MESSAGE.Signal`` per
signal of the DBC, in the DBC's order: raw values times the DBC's scale, i.e. SI units with
the rig's DBC (rad, rad/s, m, m/s, N m; choices and bit fields as numbers), empty where the
frame is another message or does not decode (wrong length).

By default the DBC is the rig's, generated (``rig.canopen.dbc_gen``) for the scaling and timing the
log's own configuration names, so a run with another encoder resolution or pulley still
decodes to the right SI values; a log without one (python-can's) gets ``canopen.dbc``.
"""

from __future__ import annotations

import csv
import os

from rig.canopen.protocol import DBC_PATH
from rig.errors import ConfigError
from rig.logs.output_file import whole_or_absent
from rig.logs.reader import read_frames, read_metadata

PathLike = str | os.PathLike[str]


def log_dbc(log: PathLike) -> str | None:
    """The rig's DBC text for the rig configuration ``log`` names, None when it names none
    (:class:`~rig.errors.LogFormatError` when the configuration does not rebuild)."""
    from rig.canopen.dbc_gen import render_dbc
    from rig.logs.run_config import rig_config_from_json

    rig = read_metadata(log).get("config", {}).get("rig")
    return None if rig is None else render_dbc(rig_config_from_json(rig))


def export_dbc_csv(log: PathLike, csv_path: PathLike, dbc: PathLike | None = None) -> int:
    """Write the frames of ``log``, decoded with ``dbc`` (default: :func:`log_dbc`, else
    ``canopen.dbc``), to ``csv_path``; returns the number of rows."""
    import cantools

    text = log_dbc(log) if dbc is None else None
    path = os.fspath(DBC_PATH if dbc is None else dbc)
    try:
        if text is not None:
            db = cantools.database.load_string(text, database_format="dbc")
        else:
            db = cantools.database.load_file(path)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise ConfigError(f"cannot load the DBC {path}: {exc}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise ConfigError(f"{path} is a diagnostics database, not a CAN one")
    columns: list[str] = []
    messages = {}
    for message in db.messages:
        messages[(message.frame_id, message.is_extended_frame)] = message
        columns += [f"{message.name}.{s.name}" for s in message.signals]
    rows = 0
    at = {c: i for i, c in enumerate(columns)}
    with (whole_or_absent(csv_path) as partial,
          open(partial, "w", newline="", encoding="utf-8") as f):
        out = csv.writer(f)
        out.writerow(["rx_ns", "tx_ns", "sender", "id", "message", "data", *columns])
        for tf in read_frames(log):
            fr = tf.frame
            row: list[object] = [""] * len(columns)
            m = messages.get((fr.can_id, fr.is_extended))
            if m is not None and not fr.is_remote:
                try:
                    values = m.decode(fr.data, decode_choices=False)
                except (cantools.database.DecodeError, ValueError):
                    values = {}  # the row still shows the raw data
                for name, value in values.items():  # type: ignore[union-attr]
                    row[at[f"{m.name}.{name}"]] = value
            ident = f"0x{fr.can_id:08X}" if fr.is_extended else f"0x{fr.can_id:03X}"
            out.writerow([tf.rx_ns, tf.tx_ns, tf.sender, ident, m.name if m else "",
                          "remote" if fr.is_remote else fr.data.hex(), *row])
            rows += 1
    return rows
