//! TensorBoard event files, written and read without TensorFlow.
//!
//! An event file is a sequence of TFRecords (1):
//!
//! ```text
//! u64 length (little endian) | u32 masked_crc32c(length bytes) | data | u32 masked_crc32c(data)   (1)
//! masked_crc(x) = ((crc >> 15) | (crc << 17)) + 0xa282ead8   (wrapping, CRC32C/Castagnoli)  (2)
//! ```
//!
//! Each record holds one `tensorflow.Event` protobuf. The subset used here:
//! `wall_time` (field 1, double), `step` (2, int64), `file_version` (3, string, the first
//! record: `"brain.Event:2"`), `summary` (5) with repeated `value` (1) each carrying `tag`
//! (1, string) and `simple_value` (2, float).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The `file_version` written into the first record.
pub const FILE_VERSION: &str = "brain.Event:2";

const MASK_DELTA: u32 = 0xa282_ead8;

/// Errors of event-file reading and writing.
#[derive(Debug, thiserror::Error)]
pub enum TfEventsError {
    /// I/O on `path` failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A record is truncated or its checksum does not match.
    #[error("corrupt event record at byte {offset}: {reason}")]
    Corrupt {
        /// Byte offset of the record.
        offset: usize,
        /// What failed.
        reason: String,
    },
    /// A record of the event file `path` is truncated or its checksum does not match.
    #[error("{path}: corrupt event record at byte {offset}: {reason}")]
    CorruptFile {
        /// The file.
        path: PathBuf,
        /// Byte offset of the record.
        offset: usize,
        /// What failed.
        reason: String,
    },
}

impl TfEventsError {
    /// The error with the event file it was found in.
    fn in_file(self, path: &Path) -> Self {
        match self {
            Self::Corrupt { offset, reason } => {
                Self::CorruptFile { path: path.to_path_buf(), offset, reason }
            }
            other => other,
        }
    }
}

/// Masked CRC32C of `data`, equation (2).
pub fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    (crc.rotate_right(15)).wrapping_add(MASK_DELTA)
}

/// One decoded event (the subset above).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Event {
    /// Seconds since the Unix epoch.
    pub wall_time: f64,
    /// Global step (env steps for grdc).
    pub step: i64,
    /// `Some` only in the first record.
    pub file_version: Option<String>,
    /// `(tag, simple_value)` pairs of the summary.
    pub scalars: Vec<(String, f32)>,
}

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_bytes_field(buf: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_varint(buf, u64::from(field << 3 | 2));
    put_varint(buf, bytes.len() as u64);
    buf.extend_from_slice(bytes);
}

/// Encode an event as protobuf bytes.
pub fn encode_event(event: &Event) -> Vec<u8> {
    let mut buf = Vec::with_capacity(32 + 24 * event.scalars.len());
    buf.push(1 << 3 | 1);
    buf.extend_from_slice(&event.wall_time.to_le_bytes());
    if event.step != 0 {
        buf.push(2 << 3);
        put_varint(&mut buf, event.step as u64);
    }
    if let Some(v) = &event.file_version {
        put_bytes_field(&mut buf, 3, v.as_bytes());
    }
    if !event.scalars.is_empty() {
        let mut summary = Vec::new();
        for (tag, value) in &event.scalars {
            let mut val = Vec::with_capacity(tag.len() + 8);
            put_bytes_field(&mut val, 1, tag.as_bytes());
            val.push(2 << 3 | 5);
            val.extend_from_slice(&value.to_le_bytes());
            put_bytes_field(&mut summary, 1, &val);
        }
        put_bytes_field(&mut buf, 5, &summary);
    }
    buf
}

/// Frame `data` as one TFRecord, equation (1).
pub fn frame_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

/// Writes scalar summaries to `events.out.tfevents.<unix time>.<host>`.
#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Create a new event file at `path` and write the `file_version` record. An existing file
    /// is an error (never emptied: it holds another start's rows).
    pub fn create(path: &Path, wall_time: f64) -> Result<Self, TfEventsError> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| TfEventsError::Io { path: path.to_path_buf(), source })?;
        let mut w = Self { path: path.to_path_buf(), out: BufWriter::new(file) };
        w.write_event(&Event {
            wall_time,
            step: 0,
            file_version: Some(FILE_VERSION.into()),
            scalars: vec![],
        })?;
        Ok(w)
    }

    /// Path of the file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Append one event.
    pub fn write_event(&mut self, event: &Event) -> Result<(), TfEventsError> {
        let rec = frame_record(&encode_event(event));
        self.out
            .write_all(&rec)
            .map_err(|source| TfEventsError::Io { path: self.path.clone(), source })
    }

    /// Append one event holding several scalars at `step`.
    pub fn add_scalars(
        &mut self,
        step: i64,
        wall_time: f64,
        scalars: &[(&str, f32)],
    ) -> Result<(), TfEventsError> {
        let scalars = scalars.iter().map(|(t, v)| ((*t).to_string(), *v)).collect();
        self.write_event(&Event { wall_time, step, file_version: None, scalars })
    }

    /// Flush buffered records to the OS.
    pub fn flush(&mut self) -> Result<(), TfEventsError> {
        self.out.flush().map_err(|source| TfEventsError::Io { path: self.path.clone(), source })
    }

    /// Flush and `fsync`.
    pub fn sync(&mut self) -> Result<(), TfEventsError> {
        self.flush()?;
        self.out
            .get_ref()
            .sync_all()
            .map_err(|source| TfEventsError::Io { path: self.path.clone(), source })
    }
}

/// Split `bytes` into TFRecord payloads, verifying both checksums of each record.
///
/// A truncated final record (a crash while writing) is reported as an error; use
/// [`read_records_lenient`] to drop it instead.
pub fn read_records(bytes: &[u8]) -> Result<Vec<&[u8]>, TfEventsError> {
    let (records, tail) = read_records_lenient(bytes)?;
    match tail {
        None => Ok(records),
        Some(offset) => Err(TfEventsError::Corrupt { offset, reason: "truncated record".into() }),
    }
}

/// Like [`read_records`], but a truncated final record is returned as its offset instead of
/// an error. Checksum mismatches are still errors.
pub fn read_records_lenient(bytes: &[u8]) -> Result<(Vec<&[u8]>, Option<usize>), TfEventsError> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < bytes.len() {
        if bytes.len() - pos < 12 {
            return Ok((out, Some(pos)));
        }
        let len_bytes = &bytes[pos..pos + 8];
        let len_crc = u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().expect("4 bytes"));
        if masked_crc(len_bytes) != len_crc {
            return Err(TfEventsError::Corrupt {
                offset: pos,
                reason: "length checksum mismatch".into(),
            });
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes"));
        let start = pos + 12;
        // A length past the end (any length that does not fit, however large) is a record
        // whose write did not finish.
        let left = bytes.len() - start;
        let fits = |l: &usize| l.checked_add(4).is_some_and(|need| need <= left);
        let Some(len) = usize::try_from(len).ok().filter(fits) else {
            return Ok((out, Some(pos)));
        };
        let data = &bytes[start..start + len];
        let crc =
            u32::from_le_bytes(bytes[start + len..start + len + 4].try_into().expect("4 bytes"));
        if masked_crc(data) != crc {
            return Err(TfEventsError::Corrupt {
                offset: pos,
                reason: "data checksum mismatch".into(),
            });
        }
        out.push(data);
        pos = start + len + 4;
    }
    Ok((out, None))
}

struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn bad(&self, reason: &str) -> TfEventsError {
        TfEventsError::Corrupt { offset: self.pos, reason: format!("protobuf: {reason}") }
    }
    fn varint(&mut self) -> Result<u64, TfEventsError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *self.b.get(self.pos).ok_or_else(|| self.bad("truncated varint"))?;
            self.pos += 1;
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(self.bad("varint too long"))
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], TfEventsError> {
        if self.b.len() - self.pos < n {
            return Err(self.bad("truncated field"));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn done(&self) -> bool {
        self.pos >= self.b.len()
    }
    /// Skip a field of `wire` type.
    fn skip(&mut self, wire: u64) -> Result<(), TfEventsError> {
        match wire {
            0 => self.varint().map(|_| ()),
            1 => self.take(8).map(|_| ()),
            2 => {
                let n = self.varint()? as usize;
                self.take(n).map(|_| ())
            }
            5 => self.take(4).map(|_| ()),
            _ => Err(self.bad("unsupported wire type")),
        }
    }
}

/// Decode the subset of `tensorflow.Event` described in the module docs; other fields are
/// skipped.
pub fn decode_event(bytes: &[u8]) -> Result<Event, TfEventsError> {
    let mut c = Cursor { b: bytes, pos: 0 };
    let mut ev = Event::default();
    while !c.done() {
        let key = c.varint()?;
        match (key >> 3, key & 7) {
            (1, 1) => ev.wall_time = f64::from_le_bytes(c.take(8)?.try_into().expect("8 bytes")),
            (2, 0) => ev.step = c.varint()? as i64,
            (3, 2) => {
                let n = c.varint()? as usize;
                ev.file_version = Some(String::from_utf8_lossy(c.take(n)?).into_owned());
            }
            (5, 2) => {
                let n = c.varint()? as usize;
                ev.scalars.extend(decode_summary(c.take(n)?)?);
            }
            (_, wire) => c.skip(wire)?,
        }
    }
    Ok(ev)
}

fn decode_summary(bytes: &[u8]) -> Result<Vec<(String, f32)>, TfEventsError> {
    let mut c = Cursor { b: bytes, pos: 0 };
    let mut out = Vec::new();
    while !c.done() {
        let key = c.varint()?;
        if key == (1 << 3 | 2) {
            let n = c.varint()? as usize;
            let mut v = Cursor { b: c.take(n)?, pos: 0 };
            let (mut tag, mut value) = (String::new(), f32::NAN);
            while !v.done() {
                let k = v.varint()?;
                match (k >> 3, k & 7) {
                    (1, 2) => {
                        let n = v.varint()? as usize;
                        tag = String::from_utf8_lossy(v.take(n)?).into_owned();
                    }
                    (2, 5) => value = f32::from_le_bytes(v.take(4)?.try_into().expect("4 bytes")),
                    (_, wire) => v.skip(wire)?,
                }
            }
            out.push((tag, value));
        } else {
            c.skip(key & 7)?;
        }
    }
    Ok(out)
}

/// Read and decode a whole event file, verifying every checksum.
pub fn read_event_file(path: &Path) -> Result<Vec<Event>, TfEventsError> {
    let bytes = std::fs::read(path)
        .map_err(|source| TfEventsError::Io { path: path.to_path_buf(), source })?;
    read_records(&bytes)?.into_iter().map(decode_event).collect()
}

/// Rewrite an event file keeping only the records whose step is `<= max_step` (the
/// `file_version` record is always kept) and dropping a truncated final record. Used on
/// resume so the TensorBoard history has no rows past the restored checkpoint.
pub fn truncate_event_file(path: &Path, max_step: i64) -> Result<(), TfEventsError> {
    let kept = kept_records(path, max_step)?;
    write_event_file(path, &kept)
}

/// The bytes [`truncate_event_file`] would leave in `path`, read and checked (a damaged
/// record is an error) without changing the file.
pub fn kept_records(path: &Path, max_step: i64) -> Result<Vec<u8>, TfEventsError> {
    Ok(kept_events(path, max_step)?.bytes)
}

/// What [`kept_events`] keeps of an event file.
#[derive(Debug, Clone, PartialEq)]
pub struct KeptEvents {
    /// The framed records kept.
    pub bytes: Vec<u8>,
    /// A truncated last record (a write cut short) was dropped.
    pub torn: bool,
    /// The largest step of a kept scalar record, if any.
    pub last_step: Option<i64>,
}

/// [`kept_records`], saying also whether a torn last record was dropped and the last step
/// kept.
pub fn kept_events(path: &Path, max_step: i64) -> Result<KeptEvents, TfEventsError> {
    let bytes = std::fs::read(path)
        .map_err(|source| TfEventsError::Io { path: path.to_path_buf(), source })?;
    let (records, torn) = read_records_lenient(&bytes).map_err(|e| e.in_file(path))?;
    let mut out = Vec::with_capacity(bytes.len());
    let mut last_step = None;
    for rec in records {
        let ev = decode_event(rec).map_err(|e| e.in_file(path))?;
        if ev.file_version.is_some() || ev.step <= max_step {
            out.extend_from_slice(&frame_record(rec));
            if ev.file_version.is_none() {
                last_step = last_step.max(Some(ev.step));
            }
        }
    }
    Ok(KeptEvents { bytes: out, torn: torn.is_some(), last_step })
}

/// Replace event file `path` by `bytes` (framed records, e.g. from [`kept_records`]),
/// atomically.
pub fn write_event_file(path: &Path, bytes: &[u8]) -> Result<(), TfEventsError> {
    crate::atomic::atomic_write(path, bytes).map_err(|e| TfEventsError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_vector() {
        // CRC32C("123456789") = 0xE3069283 (Castagnoli check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // ((0xE3069283 >> 15) | (0xE3069283 << 17)) + 0xa282ead8 mod 2^32, by hand.
        assert_eq!(masked_crc(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn event_round_trip() {
        let ev = Event {
            wall_time: 1.7e9 + 0.25,
            step: 123_456_789_012,
            file_version: None,
            scalars: vec![("train/win_rate".into(), 0.5), ("loss/policy".into(), -1.25)],
        };
        let bytes = encode_event(&ev);
        assert_eq!(decode_event(&bytes).unwrap(), ev);
        let rec = frame_record(&bytes);
        assert_eq!(read_records(&rec).unwrap(), vec![&bytes[..]]);
    }

    #[test]
    fn corrupted_byte_is_detected() {
        let mut rec =
            frame_record(&encode_event(&Event { wall_time: 1.0, step: 5, ..Default::default() }));
        let n = rec.len();
        rec[n - 6] ^= 0x01;
        assert!(matches!(read_records(&rec), Err(TfEventsError::Corrupt { .. })));
        let truncated = &frame_record(b"abc")[..10];
        assert!(read_records(truncated).is_err());
        assert_eq!(read_records_lenient(truncated).unwrap().1, Some(0));
    }

    /// A length field (with a valid checksum) larger than the file, up to `u64::MAX`, is a
    /// record cut short, not an overflow.
    #[test]
    fn a_huge_length_is_a_truncated_record() {
        let good = frame_record(&encode_event(&Event { step: 1, ..Default::default() }));
        for len in [u64::MAX, u64::MAX - 3, 1 << 40, 100] {
            let mut bytes = good.clone();
            let at = bytes.len();
            bytes.extend_from_slice(&len.to_le_bytes());
            bytes.extend_from_slice(&masked_crc(&len.to_le_bytes()).to_le_bytes());
            bytes.extend_from_slice(b"0123456789");
            let (records, cut) = read_records_lenient(&bytes).unwrap();
            assert_eq!((records.len(), cut), (1, Some(at)), "{len}");
        }
    }

    #[test]
    fn a_corrupt_event_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.out.tfevents.1.host");
        let mut rec = frame_record(&encode_event(&Event { step: 5, ..Default::default() }));
        let n = rec.len();
        rec[n - 6] ^= 0x01;
        std::fs::write(&path, &rec).unwrap();
        let e = truncate_event_file(&path, 10).unwrap_err().to_string();
        assert!(e.contains(path.to_str().unwrap()) && e.contains("data checksum"), "{e}");
    }

    #[test]
    fn known_encoding_of_file_version_event() {
        // Hand-encoded: 09 <8-byte 0.0> 1a 0d "brain.Event:2"
        let ev = Event {
            wall_time: 0.0,
            step: 0,
            file_version: Some(FILE_VERSION.into()),
            scalars: vec![],
        };
        let mut expect = vec![0x09];
        expect.extend_from_slice(&[0; 8]);
        expect.extend_from_slice(&[0x1a, 13]);
        expect.extend_from_slice(b"brain.Event:2");
        assert_eq!(encode_event(&ev), expect);
    }
}
