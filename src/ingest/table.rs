//! Line-oriented parsing of the EuRoC CSV files and TUM trajectories.
//!
//! Hand-rolled rather than the `csv` crate: the files are plain numeric
//! tables (no quoting), every error must name the 1-based line and the
//! column as the header spells it, and a borrowed field splitter avoids a
//! heap allocation per row, which keeps a 29k-row IMU file in the
//! low milliseconds. Floats go through `str::parse::<f64>`, which is
//! correctly rounded, so values round-trip bit-identical.

use anyhow::{bail, Result};

/// How the fields of one line are separated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Separator {
    /// EuRoC CSV: `,` with optional spaces around each field.
    Comma,
    /// TUM: runs of spaces or tabs.
    Whitespace,
}

/// How the first column encodes time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TimeUnit {
    /// Integer nanoseconds (EuRoC).
    Nanoseconds,
    /// Decimal seconds (TUM), converted digit by digit so no precision is lost.
    Seconds,
}

/// One text file to parse, with the label that error messages use for it.
pub(crate) struct TextFile<'a> {
    pub label: &'a str,
    pub text: &'a str,
}

/// The layout a table is expected to have.
pub(crate) struct TableLayout<'a> {
    pub separator: Separator,
    pub time_unit: TimeUnit,
    /// Column names used in messages when the file has no usable header.
    pub default_columns: &'a [&'a str],
}

/// The data lines of a file with their 1-based line numbers: `#` lines are
/// comments (EuRoC headers, TUM comments), blank lines are skipped, a
/// trailing `\r` (CRLF files such as V1_01_easy) and a leading BOM are dropped.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.split('\n').enumerate().filter_map(|(index, line)| {
        let line = line.strip_suffix('\r').unwrap_or(line).trim();
        (!line.is_empty() && !line.starts_with('#')).then_some((index + 1, line))
    })
}

/// The first data line, used to tell a EuRoC CSV from a TUM file.
pub(crate) fn first_data_line(text: &str) -> Option<&str> {
    data_lines(text).next().map(|(_, line)| line)
}

/// Splits one line into fields without allocating.
struct Fields<'a> {
    rest: Option<&'a str>,
    separator: Separator,
}

impl<'a> Fields<'a> {
    fn new(line: &'a str, separator: Separator) -> Self {
        Fields { rest: Some(line), separator }
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = &'a str;

    fn next(&mut self) -> Option<&'a str> {
        match self.separator {
            Separator::Comma => {
                let rest = self.rest?;
                match rest.split_once(',') {
                    Some((field, tail)) => {
                        self.rest = Some(tail);
                        Some(field.trim())
                    }
                    None => {
                        self.rest = None;
                        Some(rest.trim())
                    }
                }
            }
            Separator::Whitespace => {
                let rest = self.rest?.trim_start_matches([' ', '\t']);
                if rest.is_empty() {
                    self.rest = None;
                    return None;
                }
                let end = rest.find([' ', '\t']).unwrap_or(rest.len());
                self.rest = Some(&rest[end..]);
                Some(&rest[..end])
            }
        }
    }
}

/// Column names from a `#` header line when it has the expected number of
/// columns (EuRoC `#timestamp [ns],w_RS_S_x [rad s^-1],...`); otherwise the
/// layout's defaults, so a free-text TUM comment never renames columns.
fn column_names(file: &TextFile, layout: &TableLayout) -> Vec<String> {
    let text = file.text.strip_prefix('\u{feff}').unwrap_or(file.text);
    let header = text
        .split('\n')
        .map(|line| line.strip_suffix('\r').unwrap_or(line).trim())
        .find(|line| !line.is_empty())
        .and_then(|line| line.strip_prefix('#'));
    if let Some(header) = header {
        let names: Vec<String> = Fields::new(header.trim(), layout.separator).map(str::to_string).collect();
        if names.len() == layout.default_columns.len() {
            return names;
        }
    }
    layout.default_columns.iter().map(|name| name.to_string()).collect()
}

/// One data line being parsed, so every error names file, line and column.
pub(crate) struct Row<'a> {
    file: &'a TextFile<'a>,
    columns: &'a [String],
    line_number: usize,
    line: &'a str,
    fields: Fields<'a>,
    next_column: usize,
    separator: Separator,
}

impl<'a> Row<'a> {
    /// The next field and the index of its column; too few fields is an error.
    fn next_field(&mut self) -> Result<(&'a str, usize)> {
        let column = self.next_column;
        match self.fields.next() {
            Some(field) => {
                self.next_column += 1;
                Ok((field, column))
            }
            None => self.wrong_field_count(),
        }
    }

    fn wrong_field_count<T>(&self) -> Result<T> {
        let found = Fields::new(self.line, self.separator).count();
        bail!(
            "{} line {}: expected {} fields ({}), found {}",
            self.file.label,
            self.line_number,
            self.columns.len(),
            self.columns.join(", "),
            found
        )
    }

    fn field_error<T>(&self, column: usize, message: std::fmt::Arguments) -> Result<T> {
        bail!("{} line {}, field `{}`: {}", self.file.label, self.line_number, self.columns[column], message)
    }

    /// The timestamp in the first column, as integer nanoseconds.
    pub fn timestamp(&mut self, unit: TimeUnit) -> Result<i64> {
        let (text, column) = self.next_field()?;
        let parsed = match unit {
            TimeUnit::Nanoseconds => text.parse::<i64>().ok(),
            TimeUnit::Seconds => seconds_to_ns(text),
        };
        match (parsed, unit) {
            (Some(t_ns), _) => Ok(t_ns),
            (None, TimeUnit::Nanoseconds) => {
                self.field_error(column, format_args!("`{text}` is not an integer timestamp in nanoseconds"))
            }
            (None, TimeUnit::Seconds) => self.field_error(
                column,
                format_args!("`{text}` is not a timestamp in seconds (at most 9 decimals)"),
            ),
        }
    }

    /// The next field as a float; `Ok(None)` when it is NaN or infinite and
    /// the caller skips such rows.
    fn float(&mut self, skip_non_finite: bool) -> Result<Option<f64>> {
        let (text, column) = self.next_field()?;
        match text.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(Some(value)),
            Ok(_) if skip_non_finite => Ok(None),
            Ok(_) => self.field_error(
                column,
                format_args!("`{text}` is not finite (skip such rows with --skip-bad-rows)"),
            ),
            Err(_) => self.field_error(column, format_args!("`{text}` is not a number")),
        }
    }

    /// The next field as text, for file names.
    pub fn text(&mut self) -> Result<&'a str> {
        self.next_field().map(|(text, _)| text)
    }

    /// An error naming the column just read, for callers that validate a
    /// text field themselves.
    pub fn reject_previous(&self, message: std::fmt::Arguments) -> Result<()> {
        self.field_error(self.next_column - 1, message)
    }

    /// Fails when the line has more fields than the layout.
    pub fn finish(mut self) -> Result<()> {
        match self.fields.next() {
            Some(_) => self.wrong_field_count(),
            None => Ok(()),
        }
    }
}

/// Calls `parse_row` for every data line, giving it a [`Row`] that knows
/// its file, line number and column names.
pub(crate) fn for_each_row<'a>(
    file: &'a TextFile<'a>,
    layout: &TableLayout,
    mut parse_row: impl FnMut(Row<'_>) -> Result<()>,
) -> Result<()> {
    let columns = column_names(file, layout);
    for (line_number, line) in data_lines(file.text) {
        parse_row(Row {
            file,
            columns: &columns,
            line_number,
            line,
            fields: Fields::new(line, layout.separator),
            next_column: 0,
            separator: layout.separator,
        })?;
    }
    Ok(())
}

/// Rows of a timestamp followed by `N` floats.
pub(crate) struct NumericRows<const N: usize> {
    pub rows: Vec<(i64, [f64; N])>,
    /// Rows dropped because a value was NaN or infinite (only when skipping).
    pub non_finite_skipped: usize,
}

/// Parses a table of a timestamp and `N` floats per line. A malformed row is
/// always an error; a NaN or infinite value is one unless `skip_non_finite`.
pub(crate) fn parse_numeric<const N: usize>(
    file: &TextFile,
    layout: &TableLayout,
    skip_non_finite: bool,
) -> Result<NumericRows<N>> {
    debug_assert_eq!(layout.default_columns.len(), N + 1);
    let mut parsed =
        NumericRows { rows: Vec::with_capacity(file.text.len() / (12 * (N + 1))), non_finite_skipped: 0 };
    for_each_row(file, layout, |mut row| {
        let t_ns = row.timestamp(layout.time_unit)?;
        let mut values = [0.0; N];
        let mut finite = true;
        for value in values.iter_mut() {
            match row.float(skip_non_finite)? {
                Some(v) => *value = v,
                None => finite = false,
            }
        }
        row.finish()?;
        if finite {
            parsed.rows.push((t_ns, values));
        } else {
            parsed.non_finite_skipped += 1;
        }
        Ok(())
    })?;
    Ok(parsed)
}

/// Decimal seconds (`1403715274.30214`) to integer nanoseconds, exactly:
/// the digits are shifted, never passed through a float. More than nine
/// decimals cannot be represented and are rejected rather than rounded.
pub(crate) fn seconds_to_ns(text: &str) -> Option<i64> {
    let (negative, unsigned) = match text.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, text.strip_prefix('+').unwrap_or(text)),
    };
    let (whole, fraction) = unsigned.split_once('.').unwrap_or((unsigned, ""));
    let all_digits = |s: &str| s.bytes().all(|b| b.is_ascii_digit());
    if (whole.is_empty() && fraction.is_empty())
        || !all_digits(whole)
        || !all_digits(fraction)
        || fraction.len() > 9
    {
        return None;
    }
    let whole_ns =
        if whole.is_empty() { 0 } else { whole.parse::<i64>().ok()? }.checked_mul(1_000_000_000)?;
    let fraction_ns = if fraction.is_empty() {
        0
    } else {
        fraction.parse::<i64>().ok()? * 10_i64.pow(9 - fraction.len() as u32)
    };
    let magnitude = whole_ns.checked_add(fraction_ns)?;
    Some(if negative { -magnitude } else { magnitude })
}

#[cfg(test)]
mod tests {
    use super::*;

    const IMU_LAYOUT: TableLayout = TableLayout {
        separator: Separator::Comma,
        time_unit: TimeUnit::Nanoseconds,
        default_columns: &["timestamp", "x", "y"],
    };

    fn parse(text: &str, skip: bool) -> Result<NumericRows<2>> {
        parse_numeric::<2>(&TextFile { label: "f.csv", text }, &IMU_LAYOUT, skip)
    }

    #[test]
    fn seconds_convert_digit_exact() {
        assert_eq!(seconds_to_ns("1403715274.30214"), Some(1_403_715_274_302_140_000));
        assert_eq!(seconds_to_ns("1403715274.302142976"), Some(1_403_715_274_302_142_976));
        assert_eq!(seconds_to_ns("12"), Some(12_000_000_000));
        assert_eq!(seconds_to_ns(".5"), Some(500_000_000));
        assert_eq!(seconds_to_ns("-1.25"), Some(-1_250_000_000));
        assert_eq!(seconds_to_ns("1.0000000001"), None);
        assert_eq!(seconds_to_ns("1e9"), None);
        assert_eq!(seconds_to_ns("."), None);
        assert_eq!(seconds_to_ns("99999999999999999999"), None);
    }

    #[test]
    fn header_names_columns_in_errors_and_crlf_is_accepted() {
        let text = "#t [ns], a [m], b [m]\r\n1, 0.5, 2\r\n2,0.25,x\r\n";
        let err = parse(text, false).err().unwrap().to_string();
        assert_eq!(err, "f.csv line 3, field `b [m]`: `x` is not a number");
    }

    // The digits are copied from the real V1_01_easy file on purpose.
    #[allow(clippy::excessive_precision)]
    #[test]
    fn floats_round_trip_bit_identical() {
        let text = "1,-0.0020943951023931952,9.0874956666666655\n";
        let rows = parse(text, false).unwrap().rows;
        assert_eq!(rows, vec![(1, [-0.0020943951023931952, 9.0874956666666655])]);
    }

    #[test]
    fn wrong_field_counts_are_errors() {
        let err = parse("1,2\n", false).err().unwrap().to_string();
        assert_eq!(err, "f.csv line 1: expected 3 fields (timestamp, x, y), found 2");
        let err = parse("1,2,3,4\n", false).err().unwrap().to_string();
        assert_eq!(err, "f.csv line 1: expected 3 fields (timestamp, x, y), found 4");
    }

    #[test]
    fn non_finite_values_are_errors_or_skipped() {
        let text = "1,1,2\n2,NaN,2\n3,1,inf\n4,1,2\n";
        let err = parse(text, false).err().unwrap().to_string();
        assert!(err.starts_with("f.csv line 2, field `x`: `NaN` is not finite"), "{err}");
        let parsed = parse(text, true).unwrap();
        assert_eq!(parsed.non_finite_skipped, 2);
        assert_eq!(parsed.rows.iter().map(|r| r.0).collect::<Vec<_>>(), vec![1, 4]);
    }

    #[test]
    fn whitespace_fields_split_on_runs_of_blanks() {
        let fields: Vec<&str> = Fields::new("1.5 \t2  3", Separator::Whitespace).collect();
        assert_eq!(fields, vec!["1.5", "2", "3"]);
    }
}
