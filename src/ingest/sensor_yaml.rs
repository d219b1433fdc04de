//! `sensor.yaml` / `body.yaml`: kept verbatim, flattened for MCAP metadata,
//! the extrinsics `T_BS` pulled out for the frame tree, and a camera's
//! pinhole model and the IMU's noise densities for the calibration messages.

use crate::recording::{
    positive_sensor_field, ImuNoiseModel, LensDistortion, PinholeCamera, SampledImuNoise, SensorConfig,
};
use anyhow::{bail, Result};
use serde_yaml::Value;

/// One sensor file, parsed once: the config the recording keeps, and the
/// YAML's top-level mapping, which the calibration readers
/// ([`ParsedSensor::pinhole_camera`], [`ParsedSensor::imu_noise`]) read.
pub(crate) struct ParsedSensor {
    pub(crate) config: SensorConfig,
    mapping: serde_yaml::Mapping,
    /// Names the file in errors.
    label: String,
}

/// Parses one sensor file. `name` is the folder (`cam0`) or `body`; `label`
/// names the file in errors.
pub(crate) fn parse_sensor_config(name: &str, label: &str, text: String) -> Result<ParsedSensor> {
    let document = match serde_yaml::from_str::<Value>(without_opencv_directive(&text)) {
        Ok(document) => document,
        Err(e) => bail!("{label}: unreadable YAML: {}", one_line(&e.to_string())),
    };
    let mapping = match document {
        Value::Null => serde_yaml::Mapping::new(),
        Value::Mapping(mapping) => mapping,
        _ => bail!("{label}: unreadable YAML: expected a mapping of keys at the top level"),
    };
    let mut fields = Vec::new();
    flatten("", &mapping, &mut fields);
    let t_bs = match mapping.get("T_BS") {
        Some(value) => {
            Some(parse_t_bs(value).map_err(|why| anyhow::anyhow!("{label}: field `T_BS`: {why}"))?)
        }
        None => None,
    };
    let config = SensorConfig { name: name.to_string(), yaml_text: text, fields, t_bs };
    Ok(ParsedSensor { config, mapping, label: label.to_string() })
}

/// `N` finite numbers from the list `key`; `label` names the file in errors.
fn numbers<const N: usize>(mapping: &serde_yaml::Mapping, key: &str, label: &str) -> Result<[f64; N]> {
    let Some(value) = mapping.get(key) else {
        bail!("{label}: field `{key}` is missing (expected a list of {N} numbers)");
    };
    let Value::Sequence(items) = value else {
        bail!("{label}: field `{key}` is `{}`, expected a list of {N} numbers", shown(value));
    };
    if items.len() != N {
        bail!("{label}: field `{key}` has {} numbers, expected {N}", items.len());
    }
    let mut out = [0.0; N];
    for (index, (slot, item)) in out.iter_mut().zip(items).enumerate() {
        match item.as_f64() {
            Some(number) if number.is_finite() => *slot = number,
            _ => bail!("{label}: field `{key}[{index}]` is `{}`, not a finite number", shown(item)),
        }
    }
    Ok(out)
}

impl ParsedSensor {
    /// A camera's pinhole model, when its file has `intrinsics`: `resolution`,
    /// `intrinsics` (fu, fv, cu, cv), `distortion_model` and
    /// `distortion_coefficients`, each checked with an error naming the field.
    pub(crate) fn pinhole_camera(&self) -> Result<Option<PinholeCamera>> {
        let (mapping, label) = (&self.mapping, self.label.as_str());
        if !mapping.contains_key("intrinsics") {
            return Ok(None);
        }
        if let Some(model) = mapping.get("camera_model") {
            if model.as_str() != Some("pinhole") {
                bail!("{label}: field `camera_model` is `{}`; only `pinhole` is supported", shown(model));
            }
        }
        let [width, height] = numbers::<2>(mapping, "resolution", label)?;
        let size = |v: f64, what: &str| -> Result<u32> {
            if v >= 1.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX) {
                Ok(v as u32)
            } else {
                bail!("{label}: field `resolution` has {what} {v}, not a whole number of pixels")
            }
        };
        let [fu, fv, cu, cv] = numbers::<4>(mapping, "intrinsics", label)?;
        let coefficients = numbers::<4>(mapping, "distortion_coefficients", label)?;
        let distortion = match mapping.get("distortion_model").and_then(Value::as_str) {
            Some("radial-tangential" | "radtan") => LensDistortion::RadialTangential(coefficients),
            Some("equidistant") => LensDistortion::Equidistant(coefficients),
            other => bail!(
                "{label}: field `distortion_model` is `{}`; expected radial-tangential or equidistant",
                other.unwrap_or("").escape_debug()
            ),
        };
        Ok(Some(PinholeCamera {
            camera: self.config.name.clone(),
            width: size(width, "width")?,
            height: size(height, "height")?,
            focal_px: [fu, fv],
            principal_point_px: [cu, cv],
            distortion,
        }))
    }

    /// The IMU's noise model and rate, when its file names any of
    /// [`crate::recording::IMU_NOISE_FIELDS`] (then all four and `rate_hz` are required): read
    /// from the flattened fields, the strings the file's metadata keeps.
    pub(crate) fn imu_noise(&self) -> Result<Option<SampledImuNoise>> {
        let label = self.label.as_str();
        let field = |name: &str| {
            self.config.fields.iter().find(|(key, _)| key == name).map(|(_, value)| value.as_str())
        };
        let Some(noise) = ImuNoiseModel::from_sensor_fields(field, label)? else {
            return Ok(None);
        };
        let rate_hz = positive_sensor_field(field("rate_hz"), "rate_hz", label)?;
        Ok(Some(SampledImuNoise { noise, rate_hz }))
    }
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

/// A value as an error message quotes it: on one line, control characters
/// escaped, so a broken file still gives a one-line error.
fn shown(value: &Value) -> String {
    render(value).escape_debug().to_string()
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
                return Err(format!("{dimension} must be 4, found {}", shown(size)));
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
            _ => return Err(format!("`data[{index}]` is `{}`, not a finite number", shown(item))),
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
        let config = parse_sensor_config("cam0", "cam0/sensor.yaml", CAMERA.to_string()).unwrap().config;
        let t_bs = config.t_bs.unwrap();
        assert_eq!(t_bs[3], 0.5);
        assert_eq!(t_bs[15], 1.0);
        assert_eq!(config.yaml_text, CAMERA);
        assert!(config.fields.contains(&("resolution".to_string(), "[752, 480]".to_string())));
        assert!(config.fields.contains(&("T_BS.rows".to_string(), "4".to_string())));
        assert_eq!(config.fields[0], ("sensor_type".to_string(), "camera".to_string()));
    }

    const EUROC_CAM0: &str = "sensor_type: camera\nrate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\nintrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\ndistortion_model: radial-tangential\ndistortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n";

    #[test]
    fn camera_intrinsics_and_distortion_are_read_with_their_fields() {
        let parsed = parse_sensor_config("cam0", "cam0/sensor.yaml", EUROC_CAM0.to_string()).unwrap();
        let camera = parsed.pinhole_camera().unwrap().unwrap();
        assert_eq!((camera.camera.as_str(), camera.width, camera.height), ("cam0", 752, 480));
        assert_eq!(camera.focal_px, [458.654, 457.296]);
        assert_eq!(camera.principal_point_px, [367.215, 248.375]);
        assert_eq!(
            camera.distortion,
            LensDistortion::RadialTangential([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
        );
        // A file without intrinsics (the IMU's) has no camera model.
        assert_eq!(parse_sensor_config("imu0", "x", CAMERA.into()).unwrap().pinhole_camera().unwrap(), None);
    }

    #[test]
    fn bad_camera_fields_are_errors_naming_file_and_field() {
        for (from, to, message) in [
            (
                "[458.654, 457.296, 367.215, 248.375]",
                "[458.654, 457.296]",
                "field `intrinsics` has 2 numbers, expected 4",
            ),
            (
                "radial-tangential",
                "fov",
                "field `distortion_model` is `fov`; expected radial-tangential or equidistant",
            ),
            (
                "[752, 480]",
                "[752.5, 480]",
                "field `resolution` has width 752.5, not a whole number of pixels",
            ),
            ("1.76187114e-05]", "abc]", "field `distortion_coefficients[3]` is `abc`, not a finite number"),
        ] {
            let text = EUROC_CAM0.replace(from, to);
            let parsed = parse_sensor_config("cam0", "cam0/sensor.yaml", text).unwrap();
            let err = parsed.pinhole_camera().unwrap_err().to_string();
            assert_eq!(err, format!("cam0/sensor.yaml: {message}"));
        }
    }

    const IMU: &str = "sensor_type: imu\nrate_hz: 200\ngyroscope_noise_density: 1.6968e-04\n\
        accelerometer_noise_density: 2.0000e-3\ngyroscope_random_walk: 1.9393e-05\naccelerometer_random_walk: 3.0e-3\n";

    #[test]
    fn imu_noise_needs_all_four_values_and_the_rate() {
        let parsed = parse_sensor_config("imu0", "imu0/sensor.yaml", IMU.to_string()).unwrap();
        let sampled = parsed.imu_noise().unwrap().unwrap();
        assert_eq!(sampled.noise.gyro_noise_density, 1.6968e-4);
        assert_eq!(sampled.noise.accel_random_walk, 3.0e-3);
        assert_eq!(sampled.rate_hz, 200.0);
        // σ_d² = σ_c² · rate: 2e-3² · 200.
        assert!((sampled.accel_variance() - 8e-4).abs() < 1e-15, "{}", sampled.accel_variance());
        for (removed, field) in
            [("rate_hz: 200\n", "rate_hz"), ("gyroscope_random_walk: 1.9393e-05\n", "gyroscope_random_walk")]
        {
            let parsed = parse_sensor_config("imu0", "imu0/sensor.yaml", IMU.replace(removed, "")).unwrap();
            let err = parsed.imu_noise().unwrap_err().to_string();
            assert_eq!(err, format!("imu0/sensor.yaml: field `{field}` is missing"));
        }
        let parsed =
            parse_sensor_config("imu0", "imu0/sensor.yaml", IMU.replace("3.0e-3", "-3.0e-3")).unwrap();
        let err = parsed.imu_noise().unwrap_err().to_string();
        assert_eq!(
            err,
            "imu0/sensor.yaml: field `accelerometer_random_walk` is `-0.003`, not a positive number"
        );
        assert_eq!(parse_sensor_config("cam0", "x", CAMERA.into()).unwrap().imu_noise().unwrap(), None);
    }

    #[test]
    fn a_value_spanning_lines_gives_a_one_line_error() {
        // Found by tests/properties.rs.
        // A double-quoted YAML scalar may hold a line break (`\n` escape).
        let text = IMU.replace("1.6968e-04", "\"1.6968e-04\\n2.0e-3\"");
        let parsed = parse_sensor_config("imu0", "imu0/sensor.yaml", text).unwrap();
        let err = parsed.imu_noise().unwrap_err().to_string();
        assert!(!err.contains('\n'), "{err}");
        assert!(err.contains("field `gyroscope_noise_density`"), "{err}");
    }

    #[test]
    fn opencv_directive_line_is_tolerated() {
        let text = format!("%YAML:1.0\n{CAMERA}");
        let config = parse_sensor_config("cam0", "x", text.clone()).unwrap().config;
        assert!(config.t_bs.is_some());
        assert_eq!(config.yaml_text, text);
    }

    #[test]
    fn short_extrinsics_are_an_error_naming_the_field() {
        let text = "T_BS:\n  data: [1.0, 2.0]\n".to_string();
        let err = parse_sensor_config("imu0", "imu0/sensor.yaml", text).err().unwrap().to_string();
        assert_eq!(err, "imu0/sensor.yaml: field `T_BS`: `data` has 2 numbers, expected 16");
    }

    #[test]
    fn body_without_extrinsics_has_none() {
        let config = parse_sensor_config("body", "body.yaml", "comment: Asctec Firefly MAV\n".to_string())
            .unwrap()
            .config;
        assert_eq!(config.t_bs, None);
        assert_eq!(config.fields, vec![("comment".to_string(), "Asctec Firefly MAV".to_string())]);
    }
}
