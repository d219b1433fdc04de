//! Trajectory export in the TUM format read by evo and most SLAM tools.

use anyhow::{Context, Result};
use std::io::Write;

/// Writes one `timestamp tx ty tz qx qy qz qw` line per pose, timestamp in
/// seconds printed exactly from integer nanoseconds (no f64 rounding), the
/// quaternion x, y, z, w as TUM expects.
pub fn write_tum<W: Write>(mut writer: W, poses: &[(i64, [f64; 3], [f64; 4])]) -> Result<()> {
    for (line, (t_ns, [x, y, z], [qx, qy, qz, qw])) in poses.iter().enumerate() {
        let sign = if *t_ns < 0 { "-" } else { "" };
        let magnitude = t_ns.unsigned_abs();
        writeln!(
            writer,
            "{sign}{}.{:09} {x} {y} {z} {qx} {qy} {qz} {qw}",
            magnitude / 1_000_000_000,
            magnitude % 1_000_000_000
        )
        .with_context(|| format!("writing TUM pose {} (t_ns {t_ns})", line + 1))?;
    }
    writer.flush().context("flushing TUM trajectory")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_are_written_as_tum_lines_with_exact_timestamps() {
        let poses = [
            (1_403_715_274_302_142_976, [0.5, -1.25, 2.0], [0.0, 0.0, 0.0, 1.0]),
            (-1_500_000_000, [0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]),
        ];
        let mut out = Vec::new();
        write_tum(&mut out, &poses).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "1403715274.302142976 0.5 -1.25 2 0 0 0 1\n-1.500000000 0 0 0 0.5 0.5 0.5 0.5\n"
        );
    }
}
