"""Reads a Rerun recording or blueprint file back with the rerun-sdk and prints JSON.

  read_rrd.py scalars FILE   -> {"application_id", "recording_id",
                                 "scalars": {key: {"step": [...], "value": [...]}}}
      key: the entity path for a `Scalars` entity; `entity#component` for
      each float component of an entity that holds several signals, and
      for each field of its `step:signals` struct (`/signals#plant:x1`).
  read_rrd.py views FILE     -> {"application_id", "views": [{"name", "class", "origin"}]}

Used by tests/recording.rs to check what the Rust recorder wrote.
"""

import json
import sys

from rerun.experimental import RrdReader

# The component every signal of a step is a field of (`dashboard::STEP_COMPONENT`).
STEP_COMPONENT = "step:signals"


def scalars(path):
    reader = RrdReader(path)
    [store] = reader.recordings()
    out = {}
    for chunk in reader.stream(store=store):
        if chunk.is_static:
            continue
        record = chunk.to_record_batch()
        if "step" not in record.schema.names:
            continue
        steps = record.column("step").to_pylist()
        entity = chunk.entity_path
        for field in record.schema:
            if field.name == STEP_COMPONENT:
                # One struct per row, a field per signal (`group__name` for
                # the component `group:name`), null where the step has none.
                for row_step, row in zip(steps, record.column(field.name).to_pylist()):
                    if not row:
                        continue
                    for name, value in row[0].items():
                        if value is None:
                            continue
                        key = f"{entity}#{name.replace('__', ':')}"
                        series = out.setdefault(key, {"step": [], "value": []})
                        series["step"].append(row_step)
                        series["value"].append(value)
                continue
            if ":" not in field.name or str(field.type) != "list<item: double>":
                continue
            key = entity if field.name == "Scalars:scalars" else f"{entity}#{field.name}"
            series = out.setdefault(key, {"step": [], "value": []})
            for step, value in zip(steps, record.column(field.name).to_pylist()):
                if value is None:
                    continue
                series["step"].append(step)
                series["value"].append(value[0])
    for series in out.values():
        order = sorted(range(len(series["step"])), key=lambda i: series["step"][i])
        series["step"] = [series["step"][i] for i in order]
        series["value"] = [series["value"][i] for i in order]
    return {
        "application_id": store.application_id,
        "recording_id": store.recording_id,
        "blueprints": len(reader.blueprints()),
        "scalars": out,
    }


def views(path):
    reader = RrdReader(path)
    stores = reader.blueprints()
    if len(stores) != 1:
        raise SystemExit(f"{path}: {len(stores)} blueprint stores, expected 1")
    found = {}
    for chunk in reader.stream(store=stores[0]):
        parts = chunk.entity_path.strip("/").split("/")
        if len(parts) != 2 or parts[0] != "view":
            continue
        batch = chunk.to_record_batch()
        view = found.setdefault(chunk.entity_path, {})
        for column in batch.schema.names:
            short = column.split(":")[-1]
            if short not in ("display_name", "class_identifier", "space_origin"):
                continue
            values = batch.column(column).to_pylist()
            if values:
                value = values[-1]
                view[short] = value[0] if isinstance(value, list) else value
    return {
        "application_id": stores[0].application_id,
        "views": sorted(
            (
                {
                    "name": v.get("display_name"),
                    "class": v.get("class_identifier"),
                    "origin": v.get("space_origin"),
                }
                for v in found.values()
            ),
            key=lambda v: v["name"] or "",
        ),
    }


if __name__ == "__main__":
    mode, path = sys.argv[1], sys.argv[2]
    result = {"scalars": scalars, "views": views}[mode](path)
    json.dump(result, sys.stdout)
