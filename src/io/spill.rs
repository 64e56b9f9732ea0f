//! Spill files: fixed-size records of f64 written by one pass and read back
//! by the next, forward or in reverse, in bounded memory. A spill lives in a
//! temporary file beside the output and is deleted when dropped (design.md:
//! "whatever one pass needs from the other is spilled").

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// Records read per block when reading backward.
const BLOCK_RECORDS: usize = 2048;

/// A temporary file being written beside the output, `.pignav.spill-<pid>-<tag>`:
/// removed when dropped unless [`SpillFile::finish`]ed, which hands its path
/// on (to a reader that removes it in turn).
pub(crate) struct SpillFile {
    path: PathBuf,
    out: Option<BufWriter<File>>,
}

impl SpillFile {
    pub(crate) fn create(dir: &Path, tag: &str) -> Result<Self> {
        let path = dir.join(format!(".pignav.spill-{}-{tag}", std::process::id()));
        let file = File::create(&path)
            .with_context(|| format!("cannot create spill file {}", path.display()))?;
        Ok(Self {
            path,
            out: Some(BufWriter::with_capacity(1 << 20, file)),
        })
    }

    pub(crate) fn write_all(&mut self, bytes: &[u8]) -> Result<()> {
        let out = self.out.as_mut().context("spill already finished")?;
        out.write_all(bytes)
            .with_context(|| format!("writing spill file {}", self.path.display()))
    }

    /// Flushes; the caller now owns (and removes) the file at the path.
    pub(crate) fn finish(mut self) -> Result<PathBuf> {
        let out = self.out.take().context("spill already finished")?;
        out.into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("flushing spill file {}", self.path.display()))?;
        Ok(std::mem::take(&mut self.path))
    }
}

impl Drop for SpillFile {
    fn drop(&mut self) {
        if self.out.is_some() {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Writes records of `W` f64 each.
pub struct SpillWriter<const W: usize> {
    file: SpillFile,
    count: u64,
}

impl<const W: usize> SpillWriter<W> {
    /// Creates `.pignav.spill-<pid>-<tag>` in `dir`.
    pub fn create(dir: &Path, tag: &str) -> Result<Self> {
        Ok(Self {
            file: SpillFile::create(dir, tag)?,
            count: 0,
        })
    }

    pub fn push(&mut self, rec: &[f64; W]) -> Result<()> {
        for v in rec {
            self.file.write_all(&v.to_le_bytes())?;
        }
        self.count += 1;
        Ok(())
    }

    pub fn len(&self) -> u64 {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Flushes and turns the file into a reader (the file is deleted when the reader drops).
    pub fn finish(self) -> Result<Spill<W>> {
        Ok(Spill {
            path: self.file.finish()?,
            count: self.count,
        })
    }
}

/// A finished spill file; deleted on drop.
pub struct Spill<const W: usize> {
    path: PathBuf,
    count: u64,
}

impl<const W: usize> Spill<W> {
    pub fn len(&self) -> u64 {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Reads the records in the order written (`reverse = false`) or backward.
    pub fn reader(&self, reverse: bool) -> Result<SpillReader<W>> {
        let file = File::open(&self.path)
            .with_context(|| format!("cannot open spill file {}", self.path.display()))?;
        let len = file.metadata()?.len();
        if len != self.count * (W as u64) * 8 {
            bail!(
                "spill file {} has {len} bytes, expected {} records",
                self.path.display(),
                self.count
            );
        }
        Ok(SpillReader {
            file,
            reverse,
            next: if reverse { self.count } else { 0 },
            count: self.count,
            buf: Vec::new(),
            buf_start: 0,
        })
    }
}

impl<const W: usize> Drop for Spill<W> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Block-buffered record reader, forward or backward.
pub struct SpillReader<const W: usize> {
    file: File,
    reverse: bool,
    /// Forward: index of the next record; backward: one past it.
    next: u64,
    count: u64,
    buf: Vec<[f64; W]>,
    /// Record index of buf[0].
    buf_start: u64,
}

impl<const W: usize> SpillReader<W> {
    fn load(&mut self, start: u64, n: u64) -> Result<()> {
        self.file.seek(SeekFrom::Start(start * W as u64 * 8))?;
        let mut bytes = vec![0u8; (n as usize) * W * 8];
        self.file.read_exact(&mut bytes)?;
        self.buf = bytes
            .chunks_exact(W * 8)
            .map(|c| {
                let mut r = [0.0; W];
                for (i, v) in r.iter_mut().enumerate() {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(&c[i * 8..i * 8 + 8]);
                    *v = f64::from_le_bytes(b);
                }
                r
            })
            .collect();
        self.buf_start = start;
        Ok(())
    }

    /// The record at `idx`, in any order (a block from `idx` on is loaded
    /// when it is not buffered, so ascending reads are block-buffered).
    pub fn get(&mut self, idx: u64) -> Result<[f64; W]> {
        if idx >= self.count {
            bail!("spill record {idx} of {}: out of range", self.count);
        }
        if !(idx >= self.buf_start && idx < self.buf_start + self.buf.len() as u64) {
            self.load(idx, (BLOCK_RECORDS as u64).min(self.count - idx))?;
        }
        Ok(self.buf[(idx - self.buf_start) as usize])
    }

    /// The first index whose record fails `pred`, for records on which `pred`
    /// holds for a prefix (binary search with [`Self::get`]).
    pub fn partition_point(&mut self, mut pred: impl FnMut(&[f64; W]) -> bool) -> Result<u64> {
        let (mut lo, mut hi) = (0, self.count);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if pred(&self.get(mid)?) {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        Ok(lo)
    }

    pub fn next_record(&mut self) -> Result<Option<[f64; W]>> {
        let idx = if self.reverse {
            if self.next == 0 {
                return Ok(None);
            }
            self.next - 1
        } else {
            if self.next >= self.count {
                return Ok(None);
            }
            self.next
        };
        let in_buf = idx >= self.buf_start && idx < self.buf_start + self.buf.len() as u64;
        if !in_buf {
            let n = BLOCK_RECORDS as u64;
            let (start, len) = if self.reverse {
                let start = (idx + 1).saturating_sub(n);
                (start, idx + 1 - start)
            } else {
                (idx, n.min(self.count - idx))
            };
            self.load(start, len)?;
        }
        let rec = self.buf[(idx - self.buf_start) as usize];
        if self.reverse {
            self.next -= 1;
        } else {
            self.next += 1;
        }
        Ok(Some(rec))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_read_back_forward_and_reverse() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = SpillWriter::<3>::create(dir.path(), "t").unwrap();
        // More than two blocks, not a multiple of the block size.
        let n = 2 * BLOCK_RECORDS + 17;
        for i in 0..n {
            w.push(&[i as f64, -(i as f64), 0.5]).unwrap();
        }
        let s = w.finish().unwrap();
        let mut r = s.reader(false).unwrap();
        for i in 0..n {
            assert_eq!(r.next_record().unwrap().unwrap()[0], i as f64);
        }
        assert!(r.next_record().unwrap().is_none());
        let mut r = s.reader(true).unwrap();
        for i in (0..n).rev() {
            assert_eq!(r.next_record().unwrap().unwrap()[1], -(i as f64));
        }
        assert!(r.next_record().unwrap().is_none());
        // Random access, across blocks and back.
        for i in [n - 1, 0, BLOCK_RECORDS + 3, 1, n - 1] {
            assert_eq!(r.get(i as u64).unwrap()[0], i as f64);
        }
        assert!(r.get(n as u64).is_err());
        drop(r);
        drop(s);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "spill removed"
        );
    }
}
