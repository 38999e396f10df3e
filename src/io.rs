//! File I/O shared by every stage: atomic writes, `.npy` tables (streamed and whole), JSON.
//!
//! Every output goes to `<name>.tmp` in the same directory and is renamed into place
//! once complete, so an interrupted stage leaves the old file or the new one, never a
//! torn one. Every read error names the file and what was expected.

use anyhow::{bail, Context, Result};
use ndarray::{Array, Dimension};
use ndarray_npy::{ReadNpyExt, WritableElement, WriteNpyExt};
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Temporary sibling of `path` used while it is being written.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Creates the parent directory of `path` if needed.
pub fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            fs::create_dir_all(dir)
                .with_context(|| format!("cannot create directory {}", dir.display()))?;
        }
    }
    Ok(())
}

/// Writes a file atomically: `write` fills `<path>.tmp`, which is then renamed to `path`.
/// On error the temporary file is removed and `path` is left untouched.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&Path) -> Result<()>,
{
    ensure_parent(path)?;
    let tmp = tmp_path(path);
    match write(&tmp) {
        Ok(()) => fs::rename(&tmp, path)
            .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display())),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Writes bytes atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |tmp| {
        let mut f =
            File::create(tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        f.write_all(bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        f.sync_all().ok();
        Ok(())
    })
}

/// Serialises `value` as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    write_bytes_atomic(path, text.as_bytes())
}

/// Reads and parses a JSON file; errors name the file and the serde message (which names the field).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: malformed JSON", path.display()))
}

/// Writes a whole ndarray as `.npy`, atomically.
pub fn write_npy<A, D>(path: &Path, array: &Array<A, D>) -> Result<()>
where
    A: WritableElement,
    D: Dimension,
{
    write_atomic(path, |tmp| {
        let f = BufWriter::new(
            File::create(tmp).with_context(|| format!("cannot create {}", tmp.display()))?,
        );
        array
            .write_npy(f)
            .with_context(|| format!("cannot write {}", tmp.display()))
    })
}

/// Reads a `.npy` file into an ndarray of the given element type and rank, and checks
/// its shape against `expected` (use `None` for an axis of any length).
pub fn read_npy_checked<A, D>(path: &Path, expected: &[Option<usize>]) -> Result<Array<A, D>>
where
    A: ndarray_npy::ReadableElement,
    D: Dimension,
{
    let f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let array = Array::<A, D>::read_npy(std::io::BufReader::new(f)).with_context(|| {
        format!(
            "{}: not a valid .npy of dtype {} and rank {} (wrong dtype, wrong rank or truncated)",
            path.display(),
            std::any::type_name::<A>(),
            expected.len()
        )
    })?;
    let shape = array.shape();
    if shape.len() != expected.len()
        || shape
            .iter()
            .zip(expected)
            .any(|(s, e)| e.map_or(false, |e| e != *s))
    {
        bail!(
            "{}: shape {:?}, expected {}",
            path.display(),
            shape,
            format_shape(expected)
        );
    }
    Ok(array)
}

fn format_shape(expected: &[Option<usize>]) -> String {
    let parts: Vec<String> = expected
        .iter()
        .map(|e| e.map_or("N".to_string(), |v| v.to_string()))
        .collect();
    format!("({})", parts.join(", "))
}

/// Element types the streaming writer knows, with their numpy `descr`.
pub trait NpyElement: Copy {
    const DESCR: &'static str;
    fn write_le(values: &[Self], out: &mut Vec<u8>);
}

macro_rules! npy_element {
    ($t:ty, $descr:expr) => {
        impl NpyElement for $t {
            const DESCR: &'static str = $descr;
            fn write_le(values: &[Self], out: &mut Vec<u8>) {
                out.reserve(values.len() * std::mem::size_of::<$t>());
                for v in values {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    };
}
npy_element!(f32, "<f4");
npy_element!(u8, "|u1");
npy_element!(u16, "<u2");
npy_element!(u32, "<u4");

/// Builds a version-1.0 `.npy` header for a C-order array, padded to 64 bytes.
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_str = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut dict =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_str}, }}");
    let unpadded = 10 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    dict.push_str(&" ".repeat(pad));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Streams a large `.npy` to disk row block by row block, so that tables of tens of
/// millions of rays never need to be held in memory. The total shape is declared up front;
/// `finish` checks that exactly that many values were written, then renames into place.
pub struct NpyStreamWriter<T: NpyElement> {
    path: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<File>>,
    expected: usize,
    written: usize,
    buf: Vec<u8>,
    _t: std::marker::PhantomData<T>,
}

impl<T: NpyElement> NpyStreamWriter<T> {
    pub fn create(path: &Path, shape: &[usize]) -> Result<Self> {
        ensure_parent(path)?;
        let tmp = tmp_path(path);
        let f = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        out.write_all(&npy_header(T::DESCR, shape))?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            out: Some(out),
            expected: shape.iter().product(),
            written: 0,
            buf: Vec::new(),
            _t: std::marker::PhantomData,
        })
    }

    pub fn write(&mut self, values: &[T]) -> Result<()> {
        self.buf.clear();
        T::write_le(values, &mut self.buf);
        self.out
            .as_mut()
            .expect("writer used after finish")
            .write_all(&self.buf)
            .with_context(|| format!("cannot write {}", self.tmp.display()))?;
        self.written += values.len();
        Ok(())
    }

    pub fn finish(mut self) -> Result<()> {
        if self.written != self.expected {
            bail!(
                "{}: wrote {} values but the header declares {}",
                self.path.display(),
                self.written,
                self.expected
            );
        }
        let mut out = self.out.take().expect("finish called twice");
        out.flush()
            .with_context(|| format!("cannot write {}", self.tmp.display()))?;
        drop(out);
        fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("cannot rename {}", self.tmp.display()))
    }
}

impl<T: NpyElement> Drop for NpyStreamWriter<T> {
    /// An unfinished table (error or interruption) leaves no partial file behind.
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}
