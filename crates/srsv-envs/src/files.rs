//! Files srsv reads and writes, made safe against what may sit at their paths: input read with
//! a size limit (a config, a map, a sweep file or an index is small, so anything far larger, or
//! endless like `/dev/zero`, is refused after reading the limit, never read to the end), and
//! temporary files created exclusively (a leftover or a planted link is removed, never followed).

use std::io::Read;
use std::path::Path;

/// The largest config, map or sweep file read (16 MiB).
pub const MAX_INPUT_BYTES: u64 = 16 << 20;

/// The bytes of `path`, refused (`InvalidData`) beyond `cap` bytes.
pub fn read_capped(path: &Path, cap: u64) -> std::io::Result<Vec<u8>> {
    let f = std::fs::File::open(path)?;
    let mut bytes = Vec::new();
    f.take(cap + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("larger than {} MiB: not a file srsv reads", cap >> 20),
        ));
    }
    Ok(bytes)
}

/// The UTF-8 text of `path`, at most [`MAX_INPUT_BYTES`].
pub fn read_text(path: &Path) -> std::io::Result<String> {
    String::from_utf8(read_capped(path, MAX_INPUT_BYTES)?)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"))
}

/// Creates `path` as a new, empty file for writing. A leftover at `path` (a temporary file of
/// a killed process, or a planted symbolic link) is removed first, never followed: the file is
/// created with `create_new`, so a link made in between makes it fail instead of writing
/// through the link.
pub fn create_exclusive(path: &Path) -> std::io::Result<std::fs::File> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => {
            return Err(std::io::Error::new(std::io::ErrorKind::AlreadyExists, "a folder is in the way"));
        }
        Ok(_) => std::fs::remove_file(path)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    std::fs::OpenOptions::new().write(true).create_new(true).open(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endless_and_oversized_files_are_refused_after_the_limit() {
        let e = read_capped(Path::new("/dev/zero"), 1 << 10).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
        let p = std::env::temp_dir().join(format!("srsv-input-{}", std::process::id()));
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(read_capped(&p, 3).unwrap(), b"abc");
        assert!(read_capped(&p, 2).is_err());
        std::fs::write(&p, [0xff, 0xfe]).unwrap();
        assert!(read_text(&p).is_err());
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn a_planted_link_is_replaced_not_followed() {
        let dir = std::env::temp_dir().join(format!("srsv-excl-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let victim = dir.join("victim");
        std::fs::write(&victim, "precious").unwrap();
        let tmp = dir.join(".x.tmp");
        std::os::unix::fs::symlink(&victim, &tmp).unwrap();
        use std::io::Write;
        create_exclusive(&tmp).unwrap().write_all(b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
        assert_eq!(std::fs::read_to_string(&tmp).unwrap(), "new");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
