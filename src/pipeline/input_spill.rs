//! The forward pass's checked inputs, spilled for the backward pass (issue 7):
//! the backward filter reads them back in reverse instead of decompressing
//! and decoding the input file a second time. The sequence read back is
//! exactly the forward one reversed, which is what the indexed reader's
//! reverse order gives (`io::Order::Reverse`), so the backward pass sees the
//! same inputs as before; on a faulty input it now sees the forward check's
//! choices (which duplicate is kept, which overlap excluded), the same
//! samples as the forward filter.
//!
//! File layout: blocks, one per batch of the forward read, each the
//! little-endian records of the batch followed by its byte length (u64), so
//! the file reads back from its end one block at a time. Records: tag 0 IMU
//! (t_ns u64, dt_s f64, dtheta_rad 3 f64, dv_m_s 3 f64), tag 1 odometer
//! (t_ns u64, wheel count u32, ticks i64 each), tag 2 marker pass (t_ns u64,
//! id length u32, id UTF-8). The file is a temporary beside the output,
//! deleted when its writer or reader drops.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nalgebra::Vector3;

use super::process::Input;
use super::validate::Ticks;
use crate::ins::ImuIncrement;
use crate::io::spill::SpillFile;

const TAG_IMU: u8 = 0;
const TAG_ODOMETER: u8 = 1;
const TAG_PASS: u8 = 2;

/// Writes the forward read's batches.
pub(super) struct InputSpillWriter {
    file: SpillFile,
    block: Vec<u8>,
}

impl InputSpillWriter {
    /// Creates `.pignav.spill-<pid>-<tag>` in `dir`.
    pub(super) fn create(dir: &Path, tag: &str) -> Result<Self> {
        Ok(Self {
            file: SpillFile::create(dir, tag)?,
            block: Vec::new(),
        })
    }

    /// Appends one batch as a block.
    pub(super) fn push(&mut self, batch: &[Input]) -> Result<()> {
        let b = &mut self.block;
        b.clear();
        for input in batch {
            match input {
                Input::Imu(s) => {
                    b.push(TAG_IMU);
                    b.extend_from_slice(&s.t_ns.to_le_bytes());
                    b.extend_from_slice(&s.dt_s.to_le_bytes());
                    for v in s.dtheta_rad.iter().chain(s.dv_m_s.iter()) {
                        b.extend_from_slice(&v.to_le_bytes());
                    }
                }
                Input::Odometer { t_ns, ticks } => {
                    b.push(TAG_ODOMETER);
                    b.extend_from_slice(&t_ns.to_le_bytes());
                    b.extend_from_slice(&(ticks.len() as u32).to_le_bytes());
                    for k in ticks {
                        b.extend_from_slice(&k.to_le_bytes());
                    }
                }
                Input::Pass { t_ns, id } => {
                    b.push(TAG_PASS);
                    b.extend_from_slice(&t_ns.to_le_bytes());
                    b.extend_from_slice(&(id.len() as u32).to_le_bytes());
                    b.extend_from_slice(id.as_bytes());
                }
            }
        }
        b.extend_from_slice(&(b.len() as u64).to_le_bytes());
        self.file.write_all(b)
    }

    /// Flushes; the file is then read back with [`InputSpill::reverse`].
    pub(super) fn finish(self) -> Result<InputSpill> {
        Ok(InputSpill {
            path: self.file.finish()?,
        })
    }
}

/// A finished input spill; deleted on drop.
pub(super) struct InputSpill {
    path: PathBuf,
}

impl Drop for InputSpill {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl InputSpill {
    /// The inputs in reverse order, those with `start_ns <= t < end_ns` only.
    pub(super) fn reverse(self, start_ns: u64, end_ns: u64) -> Result<ReverseInputs> {
        let file = File::open(&self.path)
            .with_context(|| format!("cannot open spill file {}", self.path.display()))?;
        let pos = file.metadata()?.len();
        Ok(ReverseInputs {
            spill: self,
            file,
            pos,
            bytes: Vec::new(),
            start_ns,
            end_ns,
        })
    }
}

/// Reads an input spill's blocks from the last to the first.
pub(super) struct ReverseInputs {
    spill: InputSpill,
    file: File,
    /// End of the next block to read (bytes from the file's start).
    pos: u64,
    bytes: Vec<u8>,
    start_ns: u64,
    end_ns: u64,
}

/// Little-endian field reader over one block; `None` past its end.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_first_chunk::<N>()?;
        self.0 = rest;
        Some(*head)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }
    fn u32(&mut self) -> Option<u32> {
        self.take().map(u32::from_le_bytes)
    }
    fn f64(&mut self) -> Option<f64> {
        self.take().map(f64::from_le_bytes)
    }
    fn v3(&mut self) -> Option<Vector3<f64>> {
        Some(Vector3::new(self.f64()?, self.f64()?, self.f64()?))
    }
    fn record(&mut self) -> Option<Input> {
        let [tag] = self.take::<1>()?;
        let t_ns = self.u64()?;
        Some(match tag {
            TAG_IMU => Input::Imu(ImuIncrement {
                t_ns,
                dt_s: self.f64()?,
                dtheta_rad: self.v3()?,
                dv_m_s: self.v3()?,
            }),
            TAG_ODOMETER => {
                let n = self.u32()? as usize;
                let ticks = (0..n)
                    .map(|_| self.take().map(i64::from_le_bytes))
                    .collect::<Option<Ticks>>()?;
                Input::Odometer { t_ns, ticks }
            }
            TAG_PASS => {
                let n = self.u32()? as usize;
                if self.0.len() < n {
                    return None;
                }
                let (id, rest) = self.0.split_at(n);
                self.0 = rest;
                Input::Pass {
                    t_ns,
                    id: String::from_utf8(id.to_vec()).ok()?,
                }
            }
            _ => return None,
        })
    }
}

impl ReverseInputs {
    /// The next block's inputs in the range, in reverse order, into `out`
    /// (cleared first); `false` once the spill (or the range) is exhausted.
    pub(super) fn next_block(&mut self, out: &mut Vec<Input>) -> Result<bool> {
        out.clear();
        let path = &self.spill.path;
        let bad = |what: &str| anyhow::anyhow!("spill file {}: {what}", path.display());
        while out.is_empty() {
            if self.pos == 0 {
                return Ok(false);
            }
            if self.pos < 8 {
                return Err(bad("it ends inside a block length"));
            }
            let mut len = [0u8; 8];
            self.file.seek(SeekFrom::Start(self.pos - 8))?;
            self.file.read_exact(&mut len)?;
            let len = u64::from_le_bytes(len);
            if len > self.pos - 8 {
                return Err(bad("a block length points before the file's start"));
            }
            let start = self.pos - 8 - len;
            self.bytes.resize(len as usize, 0);
            self.file.seek(SeekFrom::Start(start))?;
            self.file
                .read_exact(&mut self.bytes)
                .with_context(|| format!("reading spill file {}", path.display()))?;
            self.pos = start;
            let mut f = Fields(&self.bytes);
            while !f.0.is_empty() {
                out.push(f.record().ok_or_else(|| bad("a damaged record"))?);
            }
            out.reverse();
            // Inputs after the range are skipped; the first one before it
            // ends the read (all the rest are earlier).
            out.retain(|i| i.t_ns() < self.end_ns);
            if let Some(k) = out.iter().position(|i| i.t_ns() < self.start_ns) {
                out.truncate(k);
                self.pos = 0;
            }
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(t_ns: u64) -> Input {
        Input::Imu(ImuIncrement {
            t_ns,
            dt_s: 0.005,
            dtheta_rad: Vector3::new(1e-6 * t_ns as f64, -0.25, f64::MIN_POSITIVE),
            dv_m_s: Vector3::new(0.049, 1e-300, -3.5),
        })
    }

    #[test]
    fn inputs_read_back_reversed_and_cut_to_the_range() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = InputSpillWriter::create(dir.path(), "inputs").unwrap();
        let mut all = Vec::new();
        // Blocks of uneven sizes (an empty one included), all three kinds.
        for (b, n) in [3usize, 0, 7, 1, 5].into_iter().enumerate() {
            let batch: Vec<Input> = (0..n)
                .map(|k| {
                    let t = (all.len() + k) as u64 * 10;
                    match (b + k) % 3 {
                        0 => imu(t),
                        1 => Input::Odometer {
                            t_ns: t,
                            ticks: Ticks::from_slice(&[t as i64, -1, i64::MAX]),
                        },
                        _ => Input::Pass {
                            t_ns: t,
                            id: format!("M-{t}é"),
                        },
                    }
                })
                .collect();
            w.push(&batch).unwrap();
            all.extend(batch);
        }
        let spill = w.finish().unwrap();
        let mut r = spill.reverse(25, 131).unwrap();
        let mut got = Vec::new();
        let mut block = Vec::new();
        while r.next_block(&mut block).unwrap() {
            assert!(!block.is_empty(), "an empty block is never returned");
            got.append(&mut block);
        }
        // Times 0..160 step 10; the range [25, 131) keeps 30..=130, reversed,
        // every field bit for bit.
        let want: Vec<&Input> = all
            .iter()
            .rev()
            .filter(|i| (25..131).contains(&i.t_ns()))
            .collect();
        assert_eq!(want.len(), 11);
        assert_eq!(got.iter().collect::<Vec<_>>(), want);
        drop(r);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "spill removed"
        );
    }

    #[test]
    fn an_unfinished_spill_is_removed() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = InputSpillWriter::create(dir.path(), "inputs").unwrap();
        w.push(&[imu(1)]).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
