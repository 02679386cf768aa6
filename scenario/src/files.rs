//! Reading a file the program did not write itself: only a regular file (a
//! FIFO or a device would block or never end), and only up to a size.

use std::io::Read;
use std::path::Path;

/// The bytes of the regular file `path`, at most `max` of them; `what` names
/// it in the errors ("a config", "a run log").
pub fn read_regular(path: &Path, max: u64, what: &str) -> Result<Vec<u8>, String> {
    use std::os::unix::fs::FileTypeExt;
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot read file: {e}"))?;
    let t = meta.file_type();
    if !t.is_file() {
        let kind = if t.is_dir() {
            "a directory"
        } else if t.is_fifo() {
            "a FIFO"
        } else if t.is_socket() {
            "a socket"
        } else if t.is_char_device() || t.is_block_device() {
            "a device"
        } else {
            "not a regular file"
        };
        return Err(format!("{kind}: {what} is read from a regular file"));
    }
    if meta.len() > max {
        return Err(format!("{} bytes, more than {max}: not {what}", meta.len()));
    }
    // The file may grow (or be swapped) between the look and the read.
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(max + 1).read_to_end(&mut bytes))
        .map_err(|e| format!("cannot read file: {e}"))?;
    if bytes.len() as u64 > max {
        return Err(format!("more than {max} bytes: not {what}"));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_up_to_a_size_are_read() {
        let dir = std::env::temp_dir().join(format!("agv-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let f = dir.join("f");
        std::fs::write(&f, b"12345").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read_regular(&f, 5, "x").as_deref(), Ok(&b"12345"[..]));
        let big = read_regular(&f, 4, "a thing").unwrap_err();
        assert!(big.contains("more than 4: not a thing"), "{big}");
        let d = read_regular(&dir, 5, "a thing").unwrap_err();
        assert!(d.starts_with("a directory"), "{d}");
        let z = read_regular(Path::new("/dev/zero"), 5, "a thing").unwrap_err();
        assert!(z.starts_with("a device"), "{z}");
        let gone = read_regular(&dir.join("none"), 5, "a thing").unwrap_err();
        assert!(gone.starts_with("cannot read file"), "{gone}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
