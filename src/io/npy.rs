//! `.npy` files, the one place that writes and reads them: whole ndarrays (ndarray-npy),
//! tables streamed to disk block by block, headers read and checked without the data,
//! and row ranges read without loading the rest of a file.
//!
//! Written files go to a temporary name and are renamed into place (see [`super`]).

use anyhow::{bail, Context, Result};
use ndarray::{Array, Dimension};
use ndarray_npy::{ReadNpyExt, WritableElement, WriteNpyExt};
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::{ensure_parent, tmp_path, write_atomic};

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
            .any(|(s, e)| e.is_some_and(|e| e != *s))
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
        // The last buffered block is written here: on a full disk this is where it fails,
        // and the partial file goes with the error (Drop no longer sees a writer).
        let done = out
            .flush()
            .with_context(|| format!("cannot write {}", self.tmp.display()))
            .and_then(|()| {
                drop(out);
                fs::rename(&self.tmp, &self.path)
                    .with_context(|| format!("cannot rename {}", self.tmp.display()))
            });
        if done.is_err() {
            let _ = fs::remove_file(&self.tmp);
        }
        done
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

/// What the header of a `.npy` file says.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyHeader {
    /// numpy dtype name (`float32`, `uint8`, …).
    pub dtype: String,
    pub shape: Vec<usize>,
    /// Byte offset of the first element.
    pub data_offset: u64,
}

/// Reads only the header of a `.npy` file and checks the data is all there.
/// Errors name the file.
pub fn read_npy_header(path: &Path) -> Result<NpyHeader> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let (header, data_offset) = read_header_dict(&mut f, path)?;
    let descr = header
        .split("'descr':")
        .nth(1)
        .and_then(|s| s.split('\'').nth(1))
        .with_context(|| format!("{}: .npy header without descr", path.display()))?;
    let dtype = dtype_name(descr).to_string();
    if header.contains("'fortran_order': True") {
        bail!("{}: Fortran-order arrays are not supported", path.display());
    }
    let shape = header_shape(&header, path)?;
    // The data must be all there: a truncated table is caught here, not mid-training.
    let data_len = f.metadata()?.len() as usize - data_offset;
    let want = shape.iter().product::<usize>() * element_size(&dtype);
    if data_len < want {
        bail!(
            "{}: truncated: {} data bytes, expected {} for shape {:?}",
            path.display(),
            data_len,
            want,
            shape
        );
    }
    Ok(NpyHeader {
        dtype,
        shape,
        data_offset: data_offset as u64,
    })
}

/// Reads the magic, the version and the header dictionary (versions 1 to 3); returns the
/// dictionary's text and the byte offset of the data after it.
fn read_header_dict(f: &mut File, path: &Path) -> Result<(String, usize)> {
    use std::io::Read;
    let mut pre = [0u8; 10];
    f.read_exact(&mut pre)
        .with_context(|| format!("{}: truncated .npy header", path.display()))?;
    if &pre[..6] != b"\x93NUMPY" {
        bail!("{}: not a .npy file (bad magic)", path.display());
    }
    // Version 1 stores the dictionary's length in 2 bytes, versions 2 and 3 in 4.
    let (hlen, skip) = match pre[6] {
        1 => (u16::from_le_bytes([pre[8], pre[9]]) as usize, 0),
        2 | 3 => {
            let mut more = [0u8; 2];
            f.read_exact(&mut more)?;
            (
                u32::from_le_bytes([pre[8], pre[9], more[0], more[1]]) as usize,
                2,
            )
        }
        v => bail!("{}: unsupported .npy version {v}", path.display()),
    };
    let mut header = vec![0u8; hlen];
    f.read_exact(&mut header)
        .with_context(|| format!("{}: truncated .npy header", path.display()))?;
    let header = String::from_utf8_lossy(&header).to_string();
    Ok((header, 10 + skip + hlen))
}

/// numpy's name of a little-endian (or byte) `descr`; other descrs are kept as they are.
fn dtype_name(descr: &str) -> &str {
    match descr {
        "<f4" => "float32",
        "<f8" => "float64",
        "|u1" | "<u1" => "uint8",
        "<u2" => "uint16",
        "<u4" => "uint32",
        "<i4" => "int32",
        "<i8" => "int64",
        other => other,
    }
}

/// The `shape` tuple of a header dictionary.
fn header_shape(header: &str, path: &Path) -> Result<Vec<usize>> {
    let shape_str = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split('(').nth(1))
        .and_then(|s| s.split(')').next())
        .with_context(|| format!("{}: .npy header without shape", path.display()))?;
    shape_str
        .split(',')
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("{}: bad shape in .npy header", path.display()))
}

/// Bytes an element of a `dtype_name` takes (1 for names it does not know).
fn element_size(dtype: &str) -> usize {
    match dtype {
        "float32" | "uint32" | "int32" => 4,
        "float64" | "int64" => 8,
        "uint16" => 2,
        _ => 1,
    }
}

/// Reads rows `offset..offset + count` of a C-order `.npy` array of `T` with `row_len`
/// elements per row, without loading the rest of the file (a full test split is
/// gigabytes; one image is one block).
pub fn read_rows<T: NpyPod>(
    path: &Path,
    row_len: usize,
    offset: usize,
    count: usize,
) -> Result<Vec<T>> {
    use std::io::{Read, Seek, SeekFrom};
    let h = read_npy_header(path)?;
    if h.dtype != T::DTYPE {
        bail!(
            "{}: dtype {}, expected {}",
            path.display(),
            h.dtype,
            T::DTYPE
        );
    }
    let rows = h.shape.first().copied().unwrap_or(0);
    let per_row: usize = h.shape.iter().skip(1).product();
    if per_row != row_len || offset + count > rows {
        bail!(
            "{}: shape {:?} cannot give rows {}..{} of {} values",
            path.display(),
            h.shape,
            offset,
            offset + count,
            row_len
        );
    }
    let size = std::mem::size_of::<T>();
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    f.seek(SeekFrom::Start(
        h.data_offset + (offset * row_len * size) as u64,
    ))
    .with_context(|| format!("cannot seek in {}", path.display()))?;
    let mut bytes = vec![0u8; count * row_len * size];
    f.read_exact(&mut bytes).with_context(|| {
        format!(
            "{}: truncated (rows {offset}..{})",
            path.display(),
            offset + count
        )
    })?;
    Ok(bytes.chunks_exact(size).map(T::from_le).collect())
}

/// Element types [`read_rows`] can decode.
pub trait NpyPod: Copy {
    const DTYPE: &'static str;
    fn from_le(bytes: &[u8]) -> Self;
}
impl NpyPod for f32 {
    const DTYPE: &'static str = "float32";
    fn from_le(b: &[u8]) -> Self {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
}
impl NpyPod for f64 {
    const DTYPE: &'static str = "float64";
    fn from_le(b: &[u8]) -> Self {
        f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
    }
}
impl NpyPod for u8 {
    const DTYPE: &'static str = "uint8";
    fn from_le(b: &[u8]) -> Self {
        b[0]
    }
}
