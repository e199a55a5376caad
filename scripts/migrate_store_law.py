"""Name the contact law in the keys of stored press records made before the law was chosen by name.

Until the sub-models were chosen by name (:mod:`dem.contact.law`), every press ran LIGGGHTS'
CDT rolling friction with the Thornton–Yin JKR form and the repulsive rolling load, and a
stored record's key held only ``rolling_model = "cdt"``.  The keys now carry ``jkr_form`` and
``rolling_load`` too, so those records would no longer be found; this script adds the names of
the law they were made with (``thornton_yin``, ``repulsive``) to each key whose parameters
lack them and renames the file to its new digest.  A record whose key already names a form is
left alone.  Nothing is re-simulated.

    python scripts/migrate_store_law.py docs/stored/diagnosis_real_standard/results [...]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from dem.atomic import write_text
from dem.diagnosis.simulators import _digest

OLD_LAW = {"rolling_model": "cdt", "jkr_form": "thornton_yin", "rolling_load": "repulsive"}


def migrate(folder: Path) -> tuple[int, int]:
    """(renamed, left) record counts of one store folder."""
    renamed = left = 0
    for path in sorted(folder.glob("*.json")):
        record = json.loads(path.read_text())
        if "key" not in record:
            left += 1
            continue
        key = json.loads(record["key"])
        params = key.get("params", {})
        if "jkr_form" in params or params.get("rolling_model", "cdt") != "cdt":
            left += 1
            continue
        params.update(OLD_LAW)
        record["key"] = json.dumps(key, sort_keys=True)
        new = path.with_name(f"{_digest(record['key'])[:24]}.json")
        write_text(new, json.dumps(record))
        if new != path:
            path.unlink()
        renamed += 1
    return renamed, left


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(arg, *migrate(Path(arg)))
