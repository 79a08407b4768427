//! The JSON Schemas of the MCAP export's channels, and the Foxglove messages built on them.
//!
//! `foxglove.SceneUpdate` and `foxglove.Log` are written here from the fields Foxglove
//! documents for them (docs.foxglove.dev, "Message schemas"); Foxglove recognises a channel
//! by the schema's name, and the schema describes the fields lbcs fills. In JSON a time is
//! `{"sec", "nsec"}` and a colour's channels run from 0 to 1.

use serde_json::{Value, json};

fn number() -> Value {
    json!({ "type": "number" })
}

fn object(properties: Value) -> Value {
    json!({ "type": "object", "properties": properties })
}

fn array_of(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

fn time_schema() -> Value {
    object(json!({ "sec": { "type": "integer" }, "nsec": { "type": "integer" } }))
}

fn xyz(names: &[&str]) -> Value {
    object(Value::Object(
        names.iter().map(|n| ((*n).to_string(), number())).collect(),
    ))
}

/// A schema of flat numbers: `step` (an integer) and the other `fields`.
pub fn numbers(title: &str, fields: &[&str]) -> Value {
    let mut properties = serde_json::Map::new();
    for f in fields {
        let kind = if *f == "step" { "integer" } else { "number" };
        properties.insert((*f).to_string(), json!({ "type": kind }));
    }
    json!({ "title": title, "type": "object", "properties": properties })
}

/// `foxglove.SceneUpdate`: entities to show (lbcs deletes none; each entity replaces the
/// one with its id).
pub fn scene_update() -> Value {
    let cylinder = object(json!({
        "pose": object(json!({
            "position": xyz(&["x", "y", "z"]),
            "orientation": xyz(&["x", "y", "z", "w"]),
        })),
        "size": xyz(&["x", "y", "z"]),
        "bottom_scale": number(),
        "top_scale": number(),
        "color": xyz(&["r", "g", "b", "a"]),
    }));
    let primitives = array_of(json!({ "type": "object" }));
    let entity = object(json!({
        "timestamp": time_schema(),
        "frame_id": { "type": "string" },
        "id": { "type": "string" },
        "lifetime": time_schema(),
        "frame_locked": { "type": "boolean" },
        "metadata": array_of(object(json!({
            "key": { "type": "string" },
            "value": { "type": "string" },
        }))),
        "arrows": primitives,
        "cubes": primitives,
        "spheres": primitives,
        "cylinders": array_of(cylinder),
        "lines": primitives,
        "triangles": primitives,
        "texts": primitives,
        "models": primitives,
    }));
    json!({
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {
            "deletions": array_of(object(json!({
                "timestamp": time_schema(),
                "type": { "type": "integer" },
                "id": { "type": "string" },
            }))),
            "entities": array_of(entity),
        },
    })
}

/// `foxglove.Log`: a line of text with its level and origin.
pub fn log() -> Value {
    json!({
        "title": "foxglove.Log",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "level": { "type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL" },
            "message": { "type": "string" },
            "name": { "type": "string" },
            "file": { "type": "string" },
            "line": { "type": "integer" },
        },
    })
}

/// A time in nanoseconds as Foxglove's JSON time.
pub fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// A flat disk of `radius` at (x, y) in the plane z = 0: a cylinder one tenth as tall as wide.
pub fn disk(x: Value, y: Value, radius: f64, rgba: [f64; 4]) -> Value {
    let [r, g, b, a] = rgba;
    json!({
        "pose": {
            "position": { "x": x, "y": y, "z": 0.0 },
            "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 },
        },
        "size": { "x": 2.0 * radius, "y": 2.0 * radius, "z": 0.2 * radius },
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": { "r": r, "g": g, "b": b, "a": a },
    })
}

/// An entity of `cylinders` in frame `world`, shown until replaced.
pub fn entity(id: &str, stamp: &Value, cylinders: Vec<Value>) -> Value {
    json!({
        "timestamp": stamp,
        "frame_id": "world",
        "id": id,
        "lifetime": { "sec": 0, "nsec": 0 },
        "frame_locked": false,
        "metadata": [],
        "arrows": [], "cubes": [], "spheres": [],
        "cylinders": cylinders,
        "lines": [], "triangles": [], "texts": [], "models": [],
    })
}
