//! Reading a configuration (or scene) file: small regular files only.

use std::path::Path;

/// Largest configuration or scene file read, bytes (a `gateway.toml` is a
/// few KiB): `--config /dev/zero` must not read forever.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// Read a regular file of at most `max` bytes whole. Devices, FIFOs and
/// directories are refused before they are opened (reading `/dev/zero` or
/// `/dev/urandom` never ends), and a bigger file is refused, not truncated.
pub fn read_small_file(path: &Path, max: u64) -> std::io::Result<String> {
    use std::io::{Error, ErrorKind, Read as _};
    let not_regular = || {
        Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (devices, FIFOs and directories are refused)",
        )
    };
    let too_big = || Error::new(ErrorKind::InvalidInput, format!("larger than {max} bytes"));
    // stat first: opening a FIFO would block until someone writes to it.
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(not_regular());
    }
    if meta.len() > max {
        return Err(too_big());
    }
    let file = std::fs::File::open(path)?;
    // The path may have been swapped between the stat and the open.
    if !file.metadata()?.is_file() {
        return Err(not_regular());
    }
    let mut text = String::new();
    file.take(max + 1).read_to_string(&mut text)?;
    if text.len() as u64 > max {
        return Err(too_big());
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn only_small_regular_files_are_read() {
        let err = |p: &str, max| read_small_file(Path::new(p), max).unwrap_err().to_string();
        assert!(err("/dev/zero", MAX_FILE_BYTES).contains("not a regular file"));
        assert!(err("/", MAX_FILE_BYTES).contains("not a regular file"));
        let path = std::env::temp_dir().join(format!("config-cap-{}.toml", std::process::id()));
        std::fs::write(&path, "0123456789").unwrap();
        assert_eq!(read_small_file(&path, 10).unwrap(), "0123456789");
        assert!(
            read_small_file(&path, 9)
                .unwrap_err()
                .to_string()
                .contains("larger than 9 bytes")
        );
        let _ = std::fs::remove_file(path);
    }
}
