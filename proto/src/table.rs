//! The benchmark table every `dynav bench` command prints: one row per measurement, with its unit
//! and the target or baseline it is held against.

/// One line of a benchmark table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// What was measured.
    pub name: String,
    /// The figure.
    pub value: f64,
    /// Its unit.
    pub unit: &'static str,
    /// Target or baseline it is held against.
    pub note: String,
}

impl Row {
    /// A row.
    pub fn new(name: impl Into<String>, value: f64, unit: &'static str, note: impl Into<String>) -> Self {
        Self { name: name.into(), value, unit, note: note.into() }
    }
}

/// Formats rows for a terminal: aligned columns, large values without decimals.
pub fn format(rows: &[Row]) -> String {
    let w = rows.iter().map(|r| r.name.len()).max().unwrap_or(10).max(11);
    let mut s = format!("{:<w$}  {:>14}  {:<10}  {}\n", "measurement", "value", "unit", "note");
    s.push_str(&format!("{}\n", "-".repeat(w + 42)));
    for r in rows {
        let v = if r.value.abs() >= 100.0 { format!("{:.0}", r.value) } else { format!("{:.3}", r.value) };
        s.push_str(&format!("{:<w$}  {:>14}  {:<10}  {}\n", r.name, v, r.unit, r.note));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_line_up() {
        let t = format(&[Row::new("a", 12345.6, "x/s", "target"), Row::new("longer name", 0.12345, "us", "")]);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[2].contains("12346") && lines[3].contains("0.123"));
        assert_eq!(lines[2].find("x/s"), lines[3].find("us"));
    }
}
