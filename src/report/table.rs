//! CSV tables written from serde records: the columns are the record's serialized field names
//! (renames and `#[serde(flatten)]` included) in declaration order, so a table has no column
//! list of its own that could drift from its record.
//!
//! csv's own `serialize` cannot write these records (it rejects the maps that `flatten`
//! produces, and cannot name the columns of nested structs), so each record is serialized
//! to JSON (streaming keeps the field order) and read back as an ordered list of fields.
//! Cells: integers as integers, floats in Rust's shortest round-trip `Display` form (`0.5`,
//! `1`), `None` as an empty cell, strings as they are.

use std::fmt;

use serde::de::{Deserialize, Deserializer, MapAccess, Visitor};
use serde::Serialize;
use serde_json::Value;

/// Why a table could not be written.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("serializing a table row: {0}")]
    Json(#[from] serde_json::Error),
    #[error("writing CSV: {0}")]
    Csv(#[from] csv::Error),
    #[error("a table row is not a flat record (field `{0}` holds a list or an object)")]
    NotFlat(String),
    #[error("table rows disagree on their columns: `{0}` vs `{1}`")]
    Columns(String, String),
}

/// The fields of one record, in serialization order.
struct OrderedFields(Vec<(String, Value)>);

impl<'de> Deserialize<'de> for OrderedFields {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OrderedFields;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<OrderedFields, A::Error> {
                let mut v = Vec::new();
                while let Some((k, x)) = m.next_entry::<String, Value>()? {
                    v.push((k, x));
                }
                Ok(OrderedFields(v))
            }
        }
        d.deserialize_map(V)
    }
}

fn fields<T: Serialize>(record: &T) -> Result<Vec<(String, Value)>, TableError> {
    let text = serde_json::to_string(record)?;
    Ok(serde_json::from_str::<OrderedFields>(&text)?.0)
}

fn cell(name: &str, v: &Value) -> Result<String, TableError> {
    Ok(match v {
        Value::Null => String::new(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => u.to_string(),
            (None, Some(i)) => i.to_string(),
            _ => n.as_f64().map(|f| format!("{f}")).unwrap_or_default(),
        },
        Value::String(s) => s.clone(),
        Value::Array(_) | Value::Object(_) => return Err(TableError::NotFlat(name.to_string())),
    })
}

/// The CSV text of `rows`: a header row of the field names, then one row per record. An
/// empty table still has its header (taken from `T::default()`).
pub fn csv_table<T: Serialize + Default>(rows: &[T]) -> Result<Vec<u8>, TableError> {
    let header: Vec<String> = fields(&T::default())?.into_iter().map(|(k, _)| k).collect();
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(&header)?;
    for r in rows {
        let f = fields(r)?;
        let names: Vec<&str> = f.iter().map(|(k, _)| k.as_str()).collect();
        if names != header {
            return Err(TableError::Columns(names.join(","), header.join(",")));
        }
        let cells = f
            .iter()
            .map(|(k, v)| cell(k, v))
            .collect::<Result<Vec<_>, _>>()?;
        w.write_record(&cells)?;
    }
    w.into_inner()
        .map_err(|e| TableError::Csv(e.into_error().into()))
}

/// The column names a table of `T` has.
pub fn columns<T: Serialize + Default>() -> Result<Vec<String>, TableError> {
    Ok(fields(&T::default())?.into_iter().map(|(k, _)| k).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, Default)]
    struct Inner {
        #[serde(rename = "MOTA")]
        mota: Option<f64>,
        ids: u64,
    }

    #[derive(Serialize, Default)]
    struct Row {
        run: String,
        thr: f64,
        #[serde(flatten)]
        inner: Inner,
    }

    #[test]
    fn columns_come_from_the_record_and_cells_keep_display_floats() {
        let rows = [
            Row {
                run: "a".into(),
                thr: 1.0,
                inner: Inner {
                    mota: Some(0.5),
                    ids: 3,
                },
            },
            Row {
                run: "b,c".into(),
                thr: 0.30000000000000004,
                inner: Inner { mota: None, ids: 0 },
            },
        ];
        let text = String::from_utf8(csv_table(&rows).unwrap()).unwrap();
        assert_eq!(
            text,
            "run,thr,MOTA,ids\na,1,0.5,3\n\"b,c\",0.30000000000000004,,0\n"
        );
        assert_eq!(
            String::from_utf8(csv_table::<Row>(&[]).unwrap()).unwrap(),
            "run,thr,MOTA,ids\n"
        );
        assert_eq!(columns::<Row>().unwrap(), ["run", "thr", "MOTA", "ids"]);
    }

    #[test]
    fn nested_lists_are_refused() {
        #[derive(Serialize, Default)]
        struct Bad {
            v: Vec<u8>,
        }
        assert!(matches!(
            csv_table(&[Bad { v: vec![1] }]),
            Err(TableError::NotFlat(_))
        ));
    }
}
