//! NumPy `.npz` export: a ZIP archive (stored, uncompressed) of `.npy` arrays, readable with
//! `numpy.load(path)` and nothing else installed; and the same arrays as JSON nested lists.
//!
//! Written by hand (`.npy` format version 1.0 and the few ZIP records needed) rather than pulling
//! a ZIP crate with compression backends: the arrays are small and stored uncompressed.

use std::io::Write;

/// An array to export: little-endian f64 or i64 data in C order with its shape.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyArray {
    /// `<f8`.
    F64 {
        /// Shape, outermost first.
        shape: Vec<usize>,
        /// Data in C order.
        data: Vec<f64>,
    },
    /// `<i8`.
    I64 {
        /// Shape, outermost first.
        shape: Vec<usize>,
        /// Data in C order.
        data: Vec<i64>,
    },
}

/// The `.npy` bytes of one array (format 1.0: the header is padded so the data is 64-aligned).
pub fn npy_bytes(a: &NpyArray) -> Vec<u8> {
    let (descr, shape) = match a {
        NpyArray::F64 { shape, .. } => ("<f8", shape),
        NpyArray::I64 { shape, .. } => ("<i8", shape),
    };
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 8 * shape.iter().product::<usize>());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    match a {
        NpyArray::F64 { data, .. } => data
            .iter()
            .for_each(|v| out.extend_from_slice(&v.to_le_bytes())),
        NpyArray::I64 { data, .. } => data
            .iter()
            .for_each(|v| out.extend_from_slice(&v.to_le_bytes())),
    }
    out
}

/// Writes a `.npz` archive of named arrays (`name` → `name.npy` inside).
pub fn write_npz(mut w: impl Write, arrays: &[(&str, NpyArray)]) -> std::io::Result<()> {
    let mut offset: u32 = 0;
    let mut central = Vec::new();
    let too_big = || std::io::Error::other("npz member larger than 4 GiB");
    for (name, a) in arrays {
        let file = format!("{name}.npy");
        let data = npy_bytes(a);
        let crc = crc32fast::hash(&data);
        let size = u32::try_from(data.len()).map_err(|_| too_big())?;
        let name_len = file.len() as u16;
        let mut local = Vec::with_capacity(30 + file.len());
        local.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        local.extend_from_slice(&20u16.to_le_bytes()); // version needed
        local.extend_from_slice(&0u16.to_le_bytes()); // flags
        local.extend_from_slice(&0u16.to_le_bytes()); // method: stored
        local.extend_from_slice(&0u16.to_le_bytes()); // time
        local.extend_from_slice(&0x21u16.to_le_bytes()); // date: 1980-01-01
        local.extend_from_slice(&crc.to_le_bytes());
        local.extend_from_slice(&size.to_le_bytes());
        local.extend_from_slice(&size.to_le_bytes());
        local.extend_from_slice(&name_len.to_le_bytes());
        local.extend_from_slice(&0u16.to_le_bytes()); // extra
        local.extend_from_slice(file.as_bytes());
        w.write_all(&local)?;
        w.write_all(&data)?;

        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes()); // made by
        central.extend_from_slice(&20u16.to_le_bytes()); // needed
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&0x21u16.to_le_bytes());
        central.extend_from_slice(&crc.to_le_bytes());
        central.extend_from_slice(&size.to_le_bytes());
        central.extend_from_slice(&size.to_le_bytes());
        central.extend_from_slice(&name_len.to_le_bytes());
        central.extend_from_slice(&[0u8; 12]); // extra, comment, disk, internal attr (2+2+2+2) + external attr (4)
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(file.as_bytes());
        offset = offset
            .checked_add(local.len() as u32)
            .and_then(|o| o.checked_add(size))
            .ok_or_else(too_big)?;
    }
    let n = arrays.len() as u16;
    w.write_all(&central)?;
    let mut end = Vec::with_capacity(22);
    end.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    end.extend_from_slice(&[0u8; 4]); // disk numbers
    end.extend_from_slice(&n.to_le_bytes());
    end.extend_from_slice(&n.to_le_bytes());
    end.extend_from_slice(&(central.len() as u32).to_le_bytes());
    end.extend_from_slice(&offset.to_le_bytes());
    end.extend_from_slice(&0u16.to_le_bytes());
    w.write_all(&end)
}

/// An array as nested JSON lists (outermost dimension first; NaN and infinities as null).
pub fn json_value(a: &NpyArray) -> serde_json::Value {
    use serde_json::Value;
    fn nest(shape: &[usize], data: &[Value]) -> Value {
        match shape.split_first() {
            None => data.first().cloned().unwrap_or(Value::Null),
            Some((&n, rest)) => {
                let stride: usize = rest.iter().product();
                Value::Array(
                    (0..n)
                        .map(|i| nest(rest, data.get(i * stride..(i + 1) * stride).unwrap_or(&[])))
                        .collect(),
                )
            }
        }
    }
    let (shape, data): (&[usize], Vec<Value>) = match a {
        NpyArray::F64 { shape, data } => (
            shape,
            data.iter()
                .map(|v| serde_json::Number::from_f64(*v).map_or(Value::Null, Value::Number))
                .collect(),
        ),
        NpyArray::I64 { shape, data } => (shape, data.iter().map(|v| Value::from(*v)).collect()),
    };
    nest(shape, &data)
}

/// Writes named arrays as one JSON object of nested lists (see [`json_value`]).
pub fn write_json(mut w: impl Write, arrays: &[(&str, NpyArray)]) -> std::io::Result<()> {
    let obj: serde_json::Map<String, serde_json::Value> = arrays
        .iter()
        .map(|(name, a)| (name.to_string(), json_value(a)))
        .collect();
    serde_json::to_writer(&mut w, &obj).map_err(std::io::Error::other)?;
    w.write_all(b"\n")?;
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_64_aligned_and_data_follows() {
        let b = npy_bytes(&NpyArray::F64 {
            shape: vec![2, 3],
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        });
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (2, 3)") && header.ends_with('\n'));
        assert_eq!(&b[10 + hlen..10 + hlen + 8], &1.0f64.to_le_bytes());
    }

    #[test]
    fn json_nests_by_shape_and_writes_nan_as_null() {
        let v = json_value(&NpyArray::F64 {
            shape: vec![2, 1, 2],
            data: vec![1.0, f64::NAN, 3.0, 4.5],
        });
        assert_eq!(v.to_string(), "[[[1.0,null]],[[3.0,4.5]]]");
        let empty = json_value(&NpyArray::I64 {
            shape: vec![0, 3],
            data: vec![],
        });
        assert_eq!(empty.to_string(), "[]");
        let zero_inner = json_value(&NpyArray::I64 {
            shape: vec![2, 0],
            data: vec![],
        });
        assert_eq!(zero_inner.to_string(), "[[],[]]");
    }

    /// Python's standard library (zipfile + struct) reads the archive back; numpy is not needed.
    #[test]
    fn python_reads_the_archive_back() {
        let Ok(py) = std::process::Command::new("python3")
            .arg("--version")
            .output()
        else {
            eprintln!("python3 not available; skipped");
            return;
        };
        assert!(py.status.success());
        let path = std::env::temp_dir().join(format!("armlearn_npz_{}.npz", std::process::id()));
        let f = std::fs::File::create(&path).unwrap();
        write_npz(
            f,
            &[
                (
                    "X",
                    NpyArray::F64 {
                        shape: vec![1, 2, 2],
                        data: vec![0.5, -1.0, 2.0, 3.25],
                    },
                ),
                (
                    "episode_id",
                    NpyArray::I64 {
                        shape: vec![1],
                        data: vec![42],
                    },
                ),
            ],
        )
        .unwrap();
        let script = r#"
import sys, zipfile, struct, ast
z = zipfile.ZipFile(sys.argv[1])
assert z.testzip() is None
for name in z.namelist():
    b = z.read(name)
    hl = struct.unpack('<H', b[8:10])[0]
    h = ast.literal_eval(b[10:10+hl].decode())
    n = 1
    for d in h['shape']: n *= d
    fmt = '<%d%s' % (n, 'd' if h['descr'] == '<f8' else 'q')
    print(name, h['shape'], list(struct.unpack(fmt, b[10+hl:])))
"#;
        let out = std::process::Command::new("python3")
            .arg("-c")
            .arg(script)
            .arg(&path)
            .output()
            .unwrap();
        let _ = std::fs::remove_file(&path);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            text.contains("X.npy (1, 2, 2) [0.5, -1.0, 2.0, 3.25]"),
            "{text}"
        );
        assert!(text.contains("episode_id.npy (1,) [42]"), "{text}");
    }
}
