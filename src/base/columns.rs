//! What each column of a CSV table means, written beside the table as a JSON sidecar in
//! the BIDS style (`x.csv` → `x.json`: one object per column with `Description`, and
//! `Units` and `Levels` where they apply), so a script or a colleague can read the units
//! without the documentation.
//!
//! A table's owner keeps a dictionary (`&[Column]`) of every column it can write; the
//! sidecar takes the columns from the table's own header, in its order, so it always
//! describes the file it sits beside.

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

/// One column's meaning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Column {
    pub name: &'static str,
    pub description: &'static str,
    /// Units in the BIDS spelling (`s`, `ms`, `D`, `mm`, `px`, `deg`), if it has any.
    pub units: Option<&'static str>,
    /// The values a categorical column takes, with their meaning.
    pub levels: &'static [(&'static str, &'static str)],
}

impl Column {
    /// A column without units or levels (a name, a count, a code).
    pub const fn plain(name: &'static str, description: &'static str) -> Self {
        Column {
            name,
            description,
            units: None,
            levels: &[],
        }
    }

    /// A column measured in `units`.
    pub const fn with_units(
        name: &'static str,
        units: &'static str,
        description: &'static str,
    ) -> Self {
        Column {
            name,
            description,
            units: Some(units),
            levels: &[],
        }
    }

    /// A categorical column taking `levels`.
    pub const fn levels(
        name: &'static str,
        description: &'static str,
        levels: &'static [(&'static str, &'static str)],
    ) -> Self {
        Column {
            name,
            description,
            units: None,
            levels,
        }
    }
}

/// The sidecar's path: the table's with `.json` for `.csv`.
pub fn sidecar_path(csv_path: &Path) -> PathBuf {
    csv_path.with_extension("json")
}

/// The header columns of `csv_text` that `dictionary` does not describe (tests use it to
/// keep every table's dictionary complete).
pub fn undescribed(csv_text: &str, dictionary: &[Column]) -> Vec<String> {
    header(csv_text)
        .into_iter()
        .filter(|name| !dictionary.iter().any(|c| c.name == name))
        .collect()
}

fn header(csv_text: &str) -> Vec<String> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(csv_text.as_bytes())
        .records()
        .next()
        .and_then(Result::ok)
        .map(|r| r.iter().map(|f| f.trim().to_string()).collect())
        .unwrap_or_default()
}

/// The BIDS-style sidecar of a table: every header column of `csv_text` the dictionary
/// describes, in header order (written by hand: `serde_json`'s map sorts its keys).
pub fn sidecar_json(csv_text: &str, dictionary: &[Column]) -> String {
    let mut entries = Vec::new();
    for name in header(csv_text) {
        let Some(column) = dictionary.iter().find(|c| c.name == name) else {
            continue;
        };
        let mut entry = Map::new();
        entry.insert("Description".into(), column.description.into());
        if let Some(units) = column.units {
            entry.insert("Units".into(), units.into());
        }
        if !column.levels.is_empty() {
            let levels: Map<String, Value> = column
                .levels
                .iter()
                .map(|(level, meaning)| ((*level).to_string(), (*meaning).into()))
                .collect();
            entry.insert("Levels".into(), Value::Object(levels));
        }
        let entry = serde_json::to_string_pretty(&Value::Object(entry))
            .expect("a map of strings serialises")
            .replace('\n', "\n  ");
        entries.push(format!("  {}: {entry}", Value::String(name)));
    }
    format!("{{\n{}\n}}\n", entries.join(",\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DICTIONARY: &[Column] = &[
        Column::plain("trial", "Trial number, from 1."),
        Column::with_units("onset_s", "s", "Stimulus onset."),
        Column::levels(
            "valid",
            "Whether the frame counts.",
            &[("1", "yes"), ("0", "no")],
        ),
    ];

    #[test]
    fn the_sidecar_follows_the_header_and_its_order() {
        let csv = "valid,trial,unknown\n1,2,3\n";
        let text = sidecar_json(csv, DICTIONARY);
        let json: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(json.as_object().unwrap().len(), 2, "{text}");
        assert!(text.find("\"valid\"").unwrap() < text.find("\"trial\"").unwrap());
        assert_eq!(json["valid"]["Levels"]["0"], "no");
        assert!(json["trial"].get("Units").is_none());
        assert_eq!(undescribed(csv, DICTIONARY), ["unknown"]);
        let timed = sidecar_json("onset_s\n0.5\n", DICTIONARY);
        assert!(timed.contains("\"Units\": \"s\""), "{timed}");
    }

    #[test]
    fn the_sidecar_sits_beside_the_table() {
        assert_eq!(
            sidecar_path(Path::new("/s/derived/trials.csv")),
            Path::new("/s/derived/trials.json")
        );
    }
}
