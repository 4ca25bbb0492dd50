//! Files written and read safely: atomic replacement (a reader, or a crash,
//! sees either the old file or the complete new one, never a half-written
//! file), the clean-up of temp files a killed writer left, and bounded
//! reads of paths given by a user (which may name a FIFO, a device or a
//! huge file).

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use thiserror::Error;

/// Distinguishes temp files of concurrent writers in one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Separates a target's name from the writer's PID in a temp file name.
const TEMP_MARK: &str = ".tmp-";

/// Replaces `path` with `bytes` atomically and durably.
///
/// Writes a temp file `.<name>.tmp-<pid>-<n>` in the same directory (so the
/// rename cannot cross file systems), fsyncs it, renames it over `path`,
/// then fsyncs the directory so the rename itself survives a power cut. On
/// any failure the temp file is removed and `path` is left as it was; a
/// writer killed before the rename leaves its temp file behind, which
/// [`remove_orphans`] recognises by the PID in its name.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let Some(name) = path.file_name() else {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "the path names no file",
        ));
    };
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let temp = dir.join(format!(
        ".{}{TEMP_MARK}{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&temp)?;
    let written = file
        .write_all(bytes)
        .and_then(|()| file.sync_all())
        .and_then(|()| {
            drop(file);
            fs::rename(&temp, path)
        });
    if let Err(e) = written {
        // Best effort: the error that matters is the one being returned.
        let _ = fs::remove_file(&temp);
        return Err(e);
    }
    File::open(&dir)?.sync_all()
}

/// A temp file of [`write_atomically`]: the target's file name and the
/// writer's PID, parsed from `.<target>.tmp-<pid>-<n>`.
fn parse_temp_name(name: &str) -> Option<(&str, u32)> {
    let rest = name.strip_prefix('.')?;
    let (target, writer) = rest.rsplit_once(TEMP_MARK)?;
    let (pid, counter) = writer.split_once('-')?;
    counter.parse::<u64>().ok()?;
    Some((target, pid.parse().ok()?))
}

/// True only if no process `pid` exists (`kill(pid, 0)` fails with ESRCH).
/// A live process, one of another user (EPERM), and PIDs that `kill` would
/// read as a process group (0, or beyond `i32::MAX`) all count as alive, so
/// that a doubt never removes a live writer's file.
fn writer_gone(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 only checks whether the process exists.
    let result = unsafe { libc::kill(pid, 0) };
    result == -1 && io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// Removes the temp files in `dir` that [`write_atomically`] left for a
/// target accepted by `is_target` (a file name) and whose writer process no
/// longer exists; returns what it removed. A live writer's temp file (this
/// process's included) is never touched. A file that vanished meanwhile (a
/// concurrent clean-up) is not an error. The PIDs are this PID namespace's:
/// writers in another container sharing the directory would look gone.
pub fn remove_orphans(dir: &Path, is_target: impl Fn(&str) -> bool) -> io::Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let Some((target, pid)) = name.to_str().and_then(parse_temp_name) else {
            continue;
        };
        if !is_target(target) || !writer_gone(pid) {
            continue;
        }
        match fs::remove_file(entry.path()) {
            Ok(()) => removed.push(entry.path()),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    removed.sort();
    Ok(removed)
}

/// Why [`read_bounded`] refused a file. The messages are reasons, to follow
/// "since" in the caller's error, which names the file.
#[derive(Debug, Error)]
pub enum ReadError {
    /// Opening, inspecting or reading failed.
    #[error("{0}")]
    Io(#[from] io::Error),
    /// The path names a directory, FIFO, socket or device: reading it could
    /// block for ever or never end.
    #[error("it is a {0}, not a regular file")]
    NotRegular(&'static str),
    /// The file holds more bytes than any valid file of its kind.
    #[error("it holds {size} bytes, more than the limit of {limit}")]
    TooLarge { size: u64, limit: u64 },
}

/// What kind of non-regular file `file_type` is, for [`ReadError::NotRegular`].
fn kind_of(file_type: fs::FileType) -> &'static str {
    if file_type.is_dir() {
        "directory"
    } else if file_type.is_fifo() {
        "FIFO"
    } else if file_type.is_socket() {
        "socket"
    } else if file_type.is_char_device() {
        "character device"
    } else if file_type.is_block_device() {
        "block device"
    } else {
        "special file"
    }
}

/// Reads a whole regular file of at most `limit` bytes.
///
/// Opens `path` once, without blocking (a FIFO would otherwise wait for a
/// writer), checks from the open handle that it is a regular file no larger
/// than `limit`, then reads at most `limit + 1` bytes, so a file that grows
/// meanwhile is refused too and nothing larger than the file (or the limit)
/// is ever allocated.
pub fn read_bounded(path: &Path, limit: u64) -> Result<Vec<u8>, ReadError> {
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    if !meta.file_type().is_file() {
        return Err(ReadError::NotRegular(kind_of(meta.file_type())));
    }
    if meta.len() > limit {
        return Err(ReadError::TooLarge {
            size: meta.len(),
            limit,
        });
    }
    // The size is at most `limit` here, a bound the caller chose.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit.saturating_add(1)).read_to_end(&mut bytes)?;
    let size = bytes.len() as u64;
    if size > limit {
        return Err(ReadError::TooLarge { size, limit });
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("deeptrack-atomic-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn replaces_the_file_and_leaves_no_temp_file() {
        let dir = scratch_dir("replace");
        let path = dir.join("a.bin");
        write_atomically(&path, b"first").unwrap();
        write_atomically(&path, b"second").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"second");
        assert_eq!(entries(&dir), ["a.bin"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_failed_rename_removes_the_temp_file() {
        let dir = scratch_dir("fail");
        // A non-empty directory cannot be replaced by a file.
        let path = dir.join("target");
        fs::create_dir(&path).unwrap();
        fs::write(path.join("keep"), b"x").unwrap();
        assert!(write_atomically(&path, b"data").is_err());
        assert_eq!(entries(&dir), ["target"]);
        assert_eq!(fs::read(path.join("keep")).unwrap(), b"x");
        assert!(write_atomically(Path::new("/"), b"data").is_err());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn temp_names_parse_back_to_target_and_writer() {
        assert_eq!(
            parse_temp_name(".checkpoint-0000000004.safetensors.tmp-4242-7"),
            Some(("checkpoint-0000000004.safetensors", 4242))
        );
        assert_eq!(
            parse_temp_name("..odd.tmp-name.tmp-17-0"),
            Some((".odd.tmp-name", 17))
        );
        for other in [
            "checkpoint-0000000004.safetensors",
            ".checkpoint.tmp-x-1",
            ".checkpoint.tmp-12",
            ".checkpoint.tmp-12-x",
            "checkpoint.tmp-12-3",
        ] {
            assert_eq!(parse_temp_name(other), None, "{other}");
        }
    }

    /// The PID of a child that has exited and been reaped: no process has it
    /// (until the kernel reuses it, which takes a full PID cycle).
    fn dead_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    /// A live process standing for a writer, killed when dropped (a failed
    /// assertion included).
    struct LiveWriter(std::process::Child);

    impl LiveWriter {
        fn spawn() -> Self {
            Self(
                std::process::Command::new("sleep")
                    .arg("600")
                    .spawn()
                    .unwrap(),
            )
        }

        fn id(&self) -> u32 {
            self.0.id()
        }

        fn end(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }

    impl Drop for LiveWriter {
        fn drop(&mut self) {
            self.end();
        }
    }

    #[test]
    fn orphans_of_dead_writers_go_and_live_writers_files_stay() {
        let dir = scratch_dir("orphans");
        let dead = dead_pid();
        let mut live = LiveWriter::spawn();
        let names = [
            format!(".a.bin.tmp-{dead}-0"),
            format!(".a.bin.tmp-{}-3", live.id()),
            format!(".a.bin.tmp-{}-1", std::process::id()),
            format!(".b.bin.tmp-{dead}-0"),
            ".a.bin.tmp-0-0".to_string(),
            "a.bin".to_string(),
        ];
        for name in &names {
            fs::write(dir.join(name), b"x").unwrap();
        }
        let removed = remove_orphans(&dir, |target| target == "a.bin").unwrap();
        assert_eq!(removed, [dir.join(&names[0])]);
        let mut left: Vec<String> = names[1..].to_vec();
        left.sort();
        assert_eq!(entries(&dir), left);
        // Once the live writer dies, its file is an orphan too.
        live.end();
        let removed = remove_orphans(&dir, |target| target == "a.bin").unwrap();
        assert_eq!(removed, [dir.join(&names[1])]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bounded_reads_refuse_special_and_large_files_before_reading() {
        let dir = scratch_dir("bounded");
        let small = dir.join("small");
        fs::write(&small, b"12345").unwrap();
        assert_eq!(read_bounded(&small, 5).unwrap(), b"12345");
        let refused = |path: &Path, limit| read_bounded(path, limit).unwrap_err().to_string();
        assert_eq!(
            refused(&small, 4),
            "it holds 5 bytes, more than the limit of 4"
        );
        assert_eq!(refused(&dir, 100), "it is a directory, not a regular file");
        assert_eq!(
            refused(Path::new("/dev/zero"), 100),
            "it is a character device, not a regular file"
        );
        // A FIFO without a writer: opening it must not block.
        let fifo = dir.join("fifo");
        let c_path = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
        assert_eq!(refused(&fifo, 100), "it is a FIFO, not a regular file");
        assert!(matches!(
            read_bounded(&dir.join("missing"), 100),
            Err(ReadError::Io(e)) if e.kind() == io::ErrorKind::NotFound
        ));
        fs::remove_dir_all(&dir).unwrap();
    }
}
