//! `sensor.yaml` / `body.yaml`: kept verbatim, flattened for MCAP metadata,
//! and the extrinsics `T_BS` pulled out for the frame tree.

use crate::recording::SensorConfig;
use anyhow::{bail, Result};
use serde_yaml::Value;

/// Parses one sensor file. `name` is the folder (`cam0`) or `body`; `label`
/// names the file in errors.
pub(crate) fn parse_sensor_config(name: &str, label: &str, text: String) -> Result<SensorConfig> {
    let document = match serde_yaml::from_str::<Value>(without_opencv_directive(&text)) {
        Ok(document) => document,
        Err(e) => bail!("{label}: unreadable YAML: {}", one_line(&e.to_string())),
    };
    let (fields, t_bs) = match &document {
        Value::Null => (Vec::new(), None),
        Value::Mapping(mapping) => {
            let mut fields = Vec::new();
            flatten("", mapping, &mut fields);
            let t_bs = match mapping.get("T_BS") {
                Some(value) => {
                    Some(parse_t_bs(value).map_err(|why| anyhow::anyhow!("{label}: field `T_BS`: {why}"))?)
                }
                None => None,
            };
            (fields, t_bs)
        }
        _ => bail!("{label}: unreadable YAML: expected a mapping of keys at the top level"),
    };
    Ok(SensorConfig { name: name.to_string(), yaml_text: text, fields, t_bs })
}

/// OpenCV writes a `%YAML:1.0` first line that YAML parsers reject; some
/// copies of the EuRoC files carry it.
fn without_opencv_directive(text: &str) -> &str {
    match text.strip_prefix("%YAML:1.0") {
        Some(rest) => rest.trim_start_matches(['\r', '\n']),
        None => text,
    }
}

fn one_line(message: &str) -> String {
    message.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Top-level scalars and lists as `key = value`; nested mappings become
/// dotted keys (`T_BS.data`), lists render as `[a, b, ...]`.
fn flatten(prefix: &str, mapping: &serde_yaml::Mapping, out: &mut Vec<(String, String)>) {
    for (key, value) in mapping {
        let key = format!("{prefix}{}", render(key));
        match value {
            Value::Mapping(inner) => flatten(&format!("{key}."), inner, out),
            other => out.push((key, render(other))),
        }
    }
}

fn render(value: &Value) -> String {
    match value {
        Value::Null => String::new(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => n.to_string(),
        Value::String(s) => s.clone(),
        Value::Sequence(items) => format!("[{}]", items.iter().map(render).collect::<Vec<_>>().join(", ")),
        Value::Mapping(mapping) => {
            let mut pairs = Vec::new();
            flatten("", mapping, &mut pairs);
            let rendered: Vec<String> = pairs.into_iter().map(|(k, v)| format!("{k}: {v}")).collect();
            format!("{{{}}}", rendered.join(", "))
        }
        Value::Tagged(tagged) => render(&tagged.value),
    }
}

/// `T_BS: {rows: 4, cols: 4, data: [16 numbers]}`, row-major.
fn parse_t_bs(value: &Value) -> std::result::Result<[f64; 16], String> {
    for dimension in ["rows", "cols"] {
        if let Some(size) = value.get(dimension) {
            if size.as_u64() != Some(4) {
                return Err(format!("{dimension} must be 4, found {}", render(size)));
            }
        }
    }
    let Some(Value::Sequence(data)) = value.get("data") else {
        return Err("expected a `data` list of 16 numbers".to_string());
    };
    if data.len() != 16 {
        return Err(format!("`data` has {} numbers, expected 16", data.len()));
    }
    let mut matrix = [0.0; 16];
    for (index, (slot, item)) in matrix.iter_mut().zip(data).enumerate() {
        match item.as_f64() {
            Some(number) if number.is_finite() => *slot = number,
            _ => return Err(format!("`data[{index}]` is `{}`, not a finite number", render(item))),
        }
    }
    Ok(matrix)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAMERA: &str = "sensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.5,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\nresolution: [752, 480]\n";

    #[test]
    fn extrinsics_and_flat_fields_are_extracted() {
        let config = parse_sensor_config("cam0", "cam0/sensor.yaml", CAMERA.to_string()).unwrap();
        let t_bs = config.t_bs.unwrap();
        assert_eq!(t_bs[3], 0.5);
        assert_eq!(t_bs[15], 1.0);
        assert_eq!(config.yaml_text, CAMERA);
        assert!(config.fields.contains(&("resolution".to_string(), "[752, 480]".to_string())));
        assert!(config.fields.contains(&("T_BS.rows".to_string(), "4".to_string())));
        assert_eq!(config.fields[0], ("sensor_type".to_string(), "camera".to_string()));
    }

    #[test]
    fn opencv_directive_line_is_tolerated() {
        let text = format!("%YAML:1.0\n{CAMERA}");
        let config = parse_sensor_config("cam0", "x", text.clone()).unwrap();
        assert!(config.t_bs.is_some());
        assert_eq!(config.yaml_text, text);
    }

    #[test]
    fn short_extrinsics_are_an_error_naming_the_field() {
        let text = "T_BS:\n  data: [1.0, 2.0]\n".to_string();
        let err = parse_sensor_config("imu0", "imu0/sensor.yaml", text).unwrap_err().to_string();
        assert_eq!(err, "imu0/sensor.yaml: field `T_BS`: `data` has 2 numbers, expected 16");
    }

    #[test]
    fn body_without_extrinsics_has_none() {
        let config =
            parse_sensor_config("body", "body.yaml", "comment: Asctec Firefly MAV\n".to_string()).unwrap();
        assert_eq!(config.t_bs, None);
        assert_eq!(config.fields, vec![("comment".to_string(), "Asctec Firefly MAV".to_string())]);
    }
}
