//! `pignav layout`: a Foxglove layout for the output of `pignav process`: a
//! Map (`/nav/fix`, `/nav/route`), a 3-D view following the tool (`/nav/pose`
//! in `launch_enu`, frame `pig` from `/tf`), plots of height, position sigmas
//! and bending strain against time, the forward/backward separation in sigmas
//! (`/nav/separation`), the innovation consistency (NIS over its expected
//! value per measurement type, forward filter, `/nav/innovations`), and the
//! log of `/nav/events`.

use std::path::Path;

use anyhow::{Result, bail};
use serde_json::{Value, json};

fn path(value: &str, label: &str) -> Value {
    json!({"value": value, "enabled": true, "timestampMethod": "receiveTime", "label": label})
}

fn plot(title: &str, paths: Vec<Value>) -> Value {
    json!({
        "title": title,
        "paths": paths,
        "showLegend": true,
        "legendDisplay": "floating",
        "showXAxisLabels": true,
        "showYAxisLabels": true,
        "isSynced": true,
        "xAxisVal": "timestamp",
    })
}

/// The measurement types of `pignav.v1.InnovationWindow.measurement`.
pub const INNOVATION_TYPES: [&str; 5] = [
    "odometer_velocity",
    "odometer_position",
    "non_holonomic",
    "zero_velocity",
    "marker",
];

/// The layout (Foxglove's layout JSON: `configById`, `layout` split tree).
pub fn layout_json() -> Value {
    json!({
        "configById": {
            "map!pignav": {
                "layer": "map",
                "zoomLevel": 15,
                "followTopic": "/nav/fix",
                "disabledTopics": [],
                "topicColors": {"/nav/fix": "#1f77b4", "/nav/route": "#ff7f0e"},
            },
            "3D!pignav": {
                "followTf": "pig",
                "followMode": "follow-position",
                "scene": {},
                "transforms": {},
                "imageMode": {},
                "cameraState": {
                    "distance": 60,
                    "perspective": true,
                    "phi": 50,
                    "thetaOffset": 45,
                    "target": [0, 0, 0],
                    "targetOffset": [0, 0, 0],
                    "targetOrientation": [0, 0, 0, 1],
                    "fovy": 45,
                    "near": 0.5,
                    "far": 5000,
                },
                "topics": {"/nav/pose": {"visible": true}},
            },
            "Plot!height": plot("Height (m, ellipsoidal)", vec![
                path("/nav/smoothed.height_m", "height m"),
            ]),
            "Plot!sigmas": plot("Position 1-sigma (m)", vec![
                path("/nav/smoothed.position_sigma_enu.x", "east"),
                path("/nav/smoothed.position_sigma_enu.y", "north"),
                path("/nav/smoothed.position_sigma_enu.z", "up"),
            ]),
            "Plot!strain": plot("Bending strain (m/m)", vec![
                path("/nav/curvature.strain_h", "horizontal"),
                path("/nav/curvature.strain_v", "vertical"),
            ]),
            "Plot!separation": plot("Forward/backward separation (sigmas)", vec![
                path("/nav/separation.position_normalized.x", "east"),
                path("/nav/separation.position_normalized.y", "north"),
                path("/nav/separation.position_normalized.z", "up"),
            ]),
            "Plot!innovations": plot("Innovation NIS / expected (forward filter; 1 = consistent)",
                INNOVATION_TYPES.iter().map(|m| path(
                    &format!("/nav/innovations{{measurement==\"{m}\"}}{{pass==\"forward\"}}.ratio"),
                    m,
                )).collect()),
            "RosOut!events": {"topicToRender": "/nav/events", "minLogLevel": 1, "searchTerms": []},
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "direction": "row",
            "first": "map!pignav",
            "second": {
                "direction": "column",
                "first": {
                    "direction": "row",
                    "first": "3D!pignav",
                    "second": {
                        "direction": "column",
                        "first": "Plot!height",
                        "second": "Plot!sigmas",
                    },
                },
                "second": {
                    "direction": "row",
                    "first": {
                        "direction": "column",
                        "first": "Plot!strain",
                        "second": {
                            "direction": "column",
                            "first": "Plot!separation",
                            "second": "Plot!innovations",
                        },
                    },
                    "second": "RosOut!events",
                },
                "splitPercentage": 65,
            },
            "splitPercentage": 40,
        },
    })
}

/// Writes the layout to `output` (an existing file only with `force`).
pub fn write_layout(output: &Path, force: bool) -> Result<()> {
    if output.exists() && !force {
        bail!("{} exists; pass --force to replace it", output.display());
    }
    let mut text = serde_json::to_string_pretty(&layout_json())?;
    text.push('\n');
    super::export::write_atomic(output, &text)
}
