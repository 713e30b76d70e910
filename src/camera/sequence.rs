//! A frame sequence on disk: a folder of frames (binary PGM, or JPEG) and `frames.csv`, their
//! index.
//!
//! `frames.csv` has a header `file,t_s` and a row per frame: the file name (relative to the
//! folder) and the time of its exposure's middle in seconds, any origin, increasing. That is what
//! `swarmsign camera render` and `--record` write and what `listen --frames` reads; frames from
//! elsewhere need only the index (e.g. from a camera driver's timestamps).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::image::GrayImage;

/// The index's file name.
pub const INDEX: &str = "frames.csv";

/// One frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// Exposure time (s).
    pub t_s: f64,
    /// The frame file.
    pub path: PathBuf,
}

/// Reads `DIR/frames.csv`; a row that cannot be read is an error naming its line.
pub fn read_index(dir: &Path) -> Result<Vec<FrameEntry>, String> {
    let index = dir.join(INDEX);
    let text = std::fs::read_to_string(&index).map_err(|e| {
        format!(
            "{}: {e} (a frame folder needs an index `file,t_s`, one row per frame)",
            index.display()
        )
    })?;
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim() == "file,t_s" => {}
        other => {
            return Err(format!(
                "{}: the first line must be `file,t_s`, got {:?}",
                index.display(),
                other.map(|(_, l)| l).unwrap_or("")
            ))
        }
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |why: &str| format!("{}:{}: {why}: {line:?}", index.display(), i + 1);
        let (file, t) = line
            .rsplit_once(',')
            .ok_or_else(|| bad("expected file,t_s"))?;
        let t_s: f64 = t.trim().parse().map_err(|_| bad("t_s is not a number"))?;
        if !t_s.is_finite() {
            return Err(bad("t_s is not finite"));
        }
        out.push(FrameEntry {
            t_s,
            path: dir.join(file.trim()),
        });
    }
    Ok(out)
}

/// Writes frames and their index as they come.
#[derive(Debug)]
pub struct FrameWriter {
    dir: PathBuf,
    index: BufWriter<std::fs::File>,
    written: usize,
}

impl FrameWriter {
    /// Creates `dir` (and its parents) and the index in it.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let mut index = BufWriter::new(std::fs::File::create(dir.join(INDEX))?);
        writeln!(index, "file,t_s")?;
        Ok(Self {
            dir: dir.to_path_buf(),
            index,
            written: 0,
        })
    }

    /// Writes the next frame, exposed at `t_s`.
    pub fn write(&mut self, t_s: f64, frame: &GrayImage) -> std::io::Result<()> {
        let name = format!("frame-{:06}.pgm", self.written);
        frame.write_pgm(&self.dir.join(&name))?;
        writeln!(self.index, "{name},{t_s:.6}")?;
        self.written += 1;
        Ok(())
    }

    /// Frames written.
    pub fn written(&self) -> usize {
        self.written
    }

    /// Flushes the index.
    pub fn finish(mut self) -> std::io::Result<usize> {
        self.index.flush()?;
        Ok(self.written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_sequence_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = FrameWriter::create(&dir.path().join("seq")).unwrap();
        w.write(0.5, &GrayImage::filled(4, 3, 9)).unwrap();
        w.write(0.533333, &GrayImage::filled(4, 3, 10)).unwrap();
        assert_eq!(w.finish().unwrap(), 2);
        let idx = read_index(&dir.path().join("seq")).unwrap();
        assert_eq!(idx.len(), 2);
        assert_eq!(idx[1].t_s, 0.533333);
        assert_eq!(GrayImage::read_pgm(&idx[1].path).unwrap().get(0, 0), 10);
    }

    #[test]
    fn a_bad_index_names_its_line() {
        let dir = tempfile::tempdir().unwrap();
        assert!(read_index(dir.path())
            .unwrap_err()
            .contains("needs an index"));
        std::fs::write(dir.path().join(INDEX), "name,time\n").unwrap();
        assert!(read_index(dir.path()).unwrap_err().contains("first line"));
        std::fs::write(dir.path().join(INDEX), "file,t_s\na.pgm,0.1\nb.pgm,soon\n").unwrap();
        let e = read_index(dir.path()).unwrap_err();
        assert!(e.contains(":3:") && e.contains("not a number"), "{e}");
    }
}
