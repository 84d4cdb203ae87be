//! JSON interchange with Python tools: nested arrays under slash-separated keys (`prev/K`, `dyn/X`).
//!
//! Arrays are row-major, outermost index first, as in the peer's fixture
//! (`shared/fixtures/README.md`). Every read names the key and the expected shape when it fails,
//! so a user can fix the file without reading our code.

use std::fmt;
use std::path::Path;

use nalgebra::{DMatrix, DVector};
use serde_json::{Map, Value};

/// A shape as it is written in messages: `T×dU×dX` with the numbers filled in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Shape(pub Vec<usize>);

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            return f.write_str("a number");
        }
        let parts: Vec<String> = self.0.iter().map(|d| d.to_string()).collect();
        write!(f, "{}", parts.join("×"))
    }
}

/// Bad input in a JSON problem or dataset: always names the key.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The file could not be read.
    #[error("cannot read {path}: {error}")]
    Read {
        /// The file.
        path: String,
        /// Why (not a `source`: the message already says it, once).
        error: std::io::Error,
    },
    /// The file is not valid JSON, or not a JSON object.
    #[error("{path} is not a JSON object: {reason}")]
    NotJson {
        /// The file.
        path: String,
        /// The parser's message (with line and column).
        reason: String,
    },
    /// A required key is absent.
    #[error("missing key \"{key}\" (expected {expected})")]
    Missing {
        /// The key.
        key: String,
        /// What was expected there.
        expected: String,
    },
    /// An array has the wrong shape (or a value is not an array / number).
    #[error("key \"{key}\": expected shape {expected}, got {got}")]
    Shape {
        /// The key.
        key: String,
        /// The expected shape.
        expected: Shape,
        /// What was found.
        got: String,
    },
    /// A value is NaN or infinite (JSON has no NaN, but Python's json writes `NaN`).
    #[error("key \"{key}\": non-finite value at index {index:?}")]
    NonFinite {
        /// The key.
        key: String,
        /// Index of the first bad entry, outermost first.
        index: Vec<usize>,
    },
    /// A value is well-formed but not acceptable (for example a covariance that is not PSD).
    #[error("key \"{key}\": {reason}")]
    Invalid {
        /// The key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// A parsed JSON object of named arrays.
#[derive(Debug, Clone)]
pub struct JsonProblem {
    map: Map<String, Value>,
}

fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(_) => "a boolean".into(),
        Value::Number(_) => "a number".into(),
        Value::String(_) => "a string".into(),
        Value::Object(_) => "an object".into(),
        Value::Array(a) => {
            // Describe the leading shape along first elements.
            let mut dims = vec![a.len()];
            let mut cur = a.first();
            while let Some(Value::Array(inner)) = cur {
                dims.push(inner.len());
                cur = inner.first();
            }
            format!("an array of shape {}", Shape(dims))
        }
    }
}

impl JsonProblem {
    /// Reads and parses a JSON object from a file.
    pub fn from_file(path: &Path) -> Result<Self, InputError> {
        let text = std::fs::read_to_string(path).map_err(|error| InputError::Read {
            path: path.display().to_string(),
            error,
        })?;
        Self::from_str(&text).map_err(|e| match e {
            InputError::NotJson { reason, .. } => InputError::NotJson {
                path: path.display().to_string(),
                reason,
            },
            other => other,
        })
    }

    /// Parses a JSON object from text. Python's `NaN`/`Infinity` tokens are accepted by the
    /// parser only as errors naming the key, never silently.
    #[allow(clippy::should_implement_trait)]
    pub fn from_str(text: &str) -> Result<Self, InputError> {
        let value: Value = match serde_json::from_str(text) {
            Ok(v) => v,
            // Python's json writes NaN / Infinity as bare tokens; read them as null so that the
            // array reader reports them as non-finite with their key and index.
            Err(e) => match python_non_finite_to_null(text) {
                Some(fixed) => serde_json::from_str(&fixed),
                None => Err(e),
            }
            .map_err(|e| InputError::NotJson {
                path: "<input>".into(),
                reason: e.to_string(),
            })?,
        };
        match value {
            Value::Object(map) => Ok(Self { map }),
            other => Err(InputError::NotJson {
                path: "<input>".into(),
                reason: format!("the top level is {}", describe(&other)),
            }),
        }
    }

    /// Wraps an existing map.
    pub fn from_map(map: Map<String, Value>) -> Self {
        Self { map }
    }

    /// Whether a key is present.
    pub fn has(&self, key: &str) -> bool {
        self.map.contains_key(key)
    }

    /// The raw value of a key, if present.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.map.get(key)
    }

    fn require(&self, key: &str, expected: &Shape) -> Result<&Value, InputError> {
        self.map.get(key).ok_or_else(|| InputError::Missing {
            key: key.into(),
            expected: expected.to_string(),
        })
    }

    /// A finite number (a 1-element array is accepted too, as numpy scalars often are written).
    pub fn scalar(&self, key: &str) -> Result<f64, InputError> {
        let v = self.require(key, &Shape(vec![]))?;
        scalar_of(key, v)
    }

    /// A finite number if the key is present.
    pub fn opt_scalar(&self, key: &str) -> Result<Option<f64>, InputError> {
        match self.map.get(key) {
            None => Ok(None),
            Some(v) => scalar_of(key, v).map(Some),
        }
    }

    /// A string if the key is present.
    pub fn opt_str(&self, key: &str) -> Result<Option<&str>, InputError> {
        match self.map.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s)),
            Some(other) => Err(InputError::Shape {
                key: key.into(),
                expected: Shape(vec![]),
                got: format!("{} (a string was expected)", describe(other)),
            }),
        }
    }

    /// Reads an array of any rank with the given shape; `None` in `shape` means "any length"
    /// (the length found is returned in the shape). Values are row-major, outermost first.
    pub fn array(
        &self,
        key: &str,
        shape: &[Option<usize>],
    ) -> Result<(Vec<usize>, Vec<f64>), InputError> {
        let expected_display = Shape(shape.iter().map(|d| d.unwrap_or(0)).collect());
        let v = self.require(key, &expected_display)?;
        let mut dims: Vec<usize> = Vec::with_capacity(shape.len());
        let mut out = Vec::new();
        let mut index = Vec::with_capacity(shape.len());
        collect(key, v, shape, 0, &mut dims, &mut out, &mut index)?;
        Ok((dims, out))
    }

    /// A vector of length `n`.
    pub fn vector(&self, key: &str, n: usize) -> Result<DVector<f64>, InputError> {
        let (_, data) = self.array(key, &[Some(n)])?;
        Ok(DVector::from_vec(data))
    }

    /// A vector of any length.
    pub fn vector_any(&self, key: &str) -> Result<DVector<f64>, InputError> {
        let (_, data) = self.array(key, &[None])?;
        Ok(DVector::from_vec(data))
    }

    /// An `r×c` matrix.
    pub fn matrix(&self, key: &str, r: usize, c: usize) -> Result<DMatrix<f64>, InputError> {
        let (_, data) = self.array(key, &[Some(r), Some(c)])?;
        Ok(DMatrix::from_row_slice(r, c, &data))
    }

    /// A `t×r` array as one vector per leading index.
    pub fn vectors(
        &self,
        key: &str,
        t: Option<usize>,
        r: usize,
    ) -> Result<Vec<DVector<f64>>, InputError> {
        let (dims, data) = self.array(key, &[t, Some(r)])?;
        Ok((0..dims[0])
            .map(|i| DVector::from_column_slice(&data[i * r..(i + 1) * r]))
            .collect())
    }

    /// A `t×r×c` array as one matrix per leading index.
    pub fn matrices(
        &self,
        key: &str,
        t: Option<usize>,
        r: usize,
        c: usize,
    ) -> Result<Vec<DMatrix<f64>>, InputError> {
        let (dims, data) = self.array(key, &[t, Some(r), Some(c)])?;
        let n = r * c;
        Ok((0..dims[0])
            .map(|i| DMatrix::from_row_slice(r, c, &data[i * n..(i + 1) * n]))
            .collect())
    }

    /// The shape of an array key without checking it (for inferring dimensions such as T, dX).
    pub fn shape_of(&self, key: &str) -> Result<Vec<usize>, InputError> {
        let v = self.require(key, &Shape(vec![]))?;
        let mut dims = Vec::new();
        let mut cur = v;
        while let Value::Array(a) = cur {
            dims.push(a.len());
            match a.first() {
                Some(first) => cur = first,
                None => break,
            }
        }
        Ok(dims)
    }
}

/// Replaces the bare tokens `NaN`, `Infinity`, `-Infinity` outside strings by `null`; `None` if
/// there are none.
fn python_non_finite_to_null(text: &str) -> Option<String> {
    let mut out = String::with_capacity(text.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut changed = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
        } else if c == '"' {
            in_string = true;
        } else {
            let token = ["-Infinity", "Infinity", "NaN"]
                .into_iter()
                .find(|t| rest.starts_with(t));
            if let Some(t) = token {
                out.push_str("null");
                rest = &rest[t.len()..];
                changed = true;
                continue;
            }
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    changed.then_some(out)
}

fn scalar_of(key: &str, v: &Value) -> Result<f64, InputError> {
    let x = match v {
        Value::Number(n) => n.as_f64(),
        Value::Array(a) if a.len() == 1 => match &a[0] {
            Value::Number(n) => n.as_f64(),
            Value::Array(b) if b.len() == 1 => b[0].as_f64(),
            _ => None,
        },
        _ => None,
    };
    match x {
        Some(x) if x.is_finite() => Ok(x),
        Some(_) => Err(InputError::NonFinite {
            key: key.into(),
            index: vec![],
        }),
        None => Err(InputError::Shape {
            key: key.into(),
            expected: Shape(vec![]),
            got: describe(v),
        }),
    }
}

fn collect(
    key: &str,
    v: &Value,
    shape: &[Option<usize>],
    depth: usize,
    dims: &mut Vec<usize>,
    out: &mut Vec<f64>,
    index: &mut Vec<usize>,
) -> Result<(), InputError> {
    let shape_err = |got: String, dims: &[usize]| {
        let expected: Vec<usize> = shape
            .iter()
            .enumerate()
            .map(|(i, d)| d.or(dims.get(i).copied()).unwrap_or(0))
            .collect();
        InputError::Shape {
            key: key.into(),
            expected: Shape(expected),
            got,
        }
    };
    if depth == shape.len() {
        return match v {
            // null is how JsonWriter writes NaN/Inf (and how Python's NaN tokens are read).
            Value::Null => Err(InputError::NonFinite {
                key: key.into(),
                index: index.clone(),
            }),
            Value::Number(n) => match n.as_f64() {
                Some(x) if x.is_finite() => {
                    out.push(x);
                    Ok(())
                }
                _ => Err(InputError::NonFinite {
                    key: key.into(),
                    index: index.clone(),
                }),
            },
            other => Err(shape_err(
                format!("{} at index {:?}", describe(other), index),
                dims,
            )),
        };
    }
    let Value::Array(items) = v else {
        return Err(shape_err(
            format!("{} at index {:?}", describe(v), index),
            dims,
        ));
    };
    if dims.len() == depth {
        if let Some(want) = shape[depth]
            && items.len() != want
        {
            let mut got = dims.clone();
            got.push(items.len());
            return Err(shape_err(
                format!(
                    "length {} along axis {} (shape so far {})",
                    items.len(),
                    depth,
                    Shape(got)
                ),
                dims,
            ));
        }
        dims.push(items.len());
    } else if items.len() != dims[depth] {
        return Err(shape_err(
            format!(
                "a ragged array: length {} at index {:?}, {} before",
                items.len(),
                index,
                dims[depth]
            ),
            dims,
        ));
    }
    for (i, item) in items.iter().enumerate() {
        index.push(i);
        collect(key, item, shape, depth + 1, dims, out, index)?;
        index.pop();
    }
    Ok(())
}

/// Builds a JSON result object of named arrays, row-major like the input.
#[derive(Debug, Default, Clone)]
pub struct JsonWriter {
    map: Map<String, Value>,
}

fn num(x: f64) -> Value {
    // JSON cannot carry NaN/Inf; write null so the reader sees it, rather than failing the write.
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

impl JsonWriter {
    /// An empty result.
    pub fn new() -> Self {
        Self::default()
    }

    /// Any JSON value.
    pub fn put_value(&mut self, key: &str, v: Value) {
        self.map.insert(key.into(), v);
    }

    /// A number.
    pub fn put_scalar(&mut self, key: &str, x: f64) {
        self.map.insert(key.into(), num(x));
    }

    /// A string.
    pub fn put_str(&mut self, key: &str, s: &str) {
        self.map.insert(key.into(), Value::String(s.into()));
    }

    /// A vector.
    pub fn put_vector(&mut self, key: &str, v: &DVector<f64>) {
        self.map.insert(key.into(), vec_value(v.as_slice()));
    }

    /// A matrix, row-major.
    pub fn put_matrix(&mut self, key: &str, m: &DMatrix<f64>) {
        self.map.insert(key.into(), mat_value(m));
    }

    /// A sequence of vectors as a 2-D array.
    pub fn put_vectors(&mut self, key: &str, vs: &[DVector<f64>]) {
        let v = vs.iter().map(|x| vec_value(x.as_slice())).collect();
        self.map.insert(key.into(), Value::Array(v));
    }

    /// A sequence of matrices as a 3-D array.
    pub fn put_matrices(&mut self, key: &str, ms: &[DMatrix<f64>]) {
        let v = ms.iter().map(mat_value).collect();
        self.map.insert(key.into(), Value::Array(v));
    }

    /// The object.
    pub fn into_value(self) -> Value {
        Value::Object(self.map)
    }

    /// Writes the object to a file (or stdout when `path` is `None`).
    pub fn write(self, path: Option<&Path>) -> std::io::Result<()> {
        let text = serde_json::to_string(&self.into_value()).map_err(std::io::Error::other)?;
        match path {
            Some(p) => std::fs::write(p, text + "\n"),
            None => {
                use std::io::Write;
                let mut out = std::io::stdout().lock();
                out.write_all(text.as_bytes())?;
                out.write_all(b"\n")
            }
        }
    }
}

fn vec_value(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|&x| num(x)).collect())
}

fn mat_value(m: &DMatrix<f64>) -> Value {
    Value::Array(
        (0..m.nrows())
            .map(|i| Value::Array((0..m.ncols()).map(|j| num(m[(i, j)])).collect()))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_matrices_row_major() {
        let p = JsonProblem::from_str(r#"{"a/K": [[[1,2,3],[4,5,6]]]}"#).unwrap();
        let m = p.matrices("a/K", Some(1), 2, 3).unwrap();
        assert_eq!(m[0][(0, 2)], 3.0);
        assert_eq!(m[0][(1, 0)], 4.0);
    }

    #[test]
    fn wrong_shape_names_key_and_expected_shape() {
        let p = JsonProblem::from_str(r#"{"prev/K": [[1,2],[3,4]]}"#).unwrap();
        let e = p.matrices("prev/K", Some(2), 2, 3).unwrap_err().to_string();
        assert!(e.contains("prev/K") && e.contains("2×2×3"), "{e}");
    }

    #[test]
    fn missing_key_is_named() {
        let p = JsonProblem::from_str("{}").unwrap();
        let e = p.vector("traj_info/x0mu", 7).unwrap_err().to_string();
        assert!(e.contains("traj_info/x0mu"), "{e}");
    }

    #[test]
    fn ragged_array_is_rejected() {
        let p = JsonProblem::from_str(r#"{"x": [[1,2],[3]]}"#).unwrap();
        assert!(matches!(
            p.array("x", &[None, None]),
            Err(InputError::Shape { .. })
        ));
    }

    #[test]
    fn non_finite_is_rejected_with_index() {
        let p = JsonProblem::from_str(r#"{"x": [1, 2]}"#).unwrap();
        assert!(p.vector("x", 2).is_ok());
        // serde_json rejects NaN tokens at parse time; huge numbers overflow to inf.
        let p = JsonProblem::from_str(r#"{"x": [1, 1e999]}"#);
        match p {
            Ok(p) => assert!(matches!(
                p.vector("x", 2),
                Err(InputError::NonFinite { .. })
            )),
            Err(e) => assert!(matches!(e, InputError::NotJson { .. })),
        }
    }

    #[test]
    fn python_nan_token_is_reported_as_non_finite_with_index() {
        let p = JsonProblem::from_str(r#"{"s": "NaN stays", "x": [[1, NaN], [-Infinity, 2]]}"#)
            .unwrap();
        match p.array("x", &[Some(2), Some(2)]) {
            Err(InputError::NonFinite { key, index }) => {
                assert_eq!(key, "x");
                assert_eq!(index, vec![0, 1]);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(p.opt_str("s").unwrap(), Some("NaN stays"));
    }

    #[test]
    fn writer_round_trips() {
        let mut w = JsonWriter::new();
        let m = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 3.0, 4.0]);
        w.put_matrices("m", std::slice::from_ref(&m));
        let p = JsonProblem::from_map(match w.into_value() {
            Value::Object(o) => o,
            _ => unreachable!(),
        });
        assert_eq!(p.matrices("m", Some(1), 2, 2).unwrap()[0], m);
    }
}
