//! `Registry::load_task_file` reads regular files of bounded size only: a FIFO, a device, a
//! folder or a file over `MAX_TASK_FILE_BYTES` is a typed `TaskFile` error, returned at once (no
//! blocking open, no read into memory), and the registry is left unchanged.

use mate_envs::registry::MAX_TASK_FILE_BYTES;
use mate_envs::{EnvError, Registry};
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

const GOOD: &str = "[[task]]\nid = \"limits-nav\"\nenv = \"mpe\"\ncollision_pen = 1\n";

/// `load_task_file(path)` on a worker thread, failing the test if it takes longer than `limit`
/// (a blocking open or an endless read would otherwise hang the whole test run).
fn load_within(path: &Path, limit: Duration) -> mate_envs::Result<Vec<String>> {
    let (tx, rx) = mpsc::channel();
    let owned = path.to_path_buf();
    std::thread::spawn(move || {
        let mut reg = Registry::builtin();
        let before = reg.ids();
        let out = reg.load_task_file(&owned);
        if out.is_err() {
            assert_eq!(reg.ids(), before, "a refused file changes nothing");
        }
        let _ = tx.send(out);
    });
    rx.recv_timeout(limit).unwrap_or_else(|_| panic!("load_task_file({}) did not return within {limit:?}", path.display()))
}

fn refused(path: &Path, needle: &str) {
    let start = Instant::now();
    let err = load_within(path, Duration::from_secs(10)).expect_err("must be refused");
    assert!(start.elapsed() < Duration::from_secs(2), "{} took {:?}", path.display(), start.elapsed());
    assert!(matches!(err, EnvError::TaskFile { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "names the file: {msg}");
    assert!(msg.contains(needle), "{msg}");
}

#[test]
fn a_good_task_file_still_loads() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("good.toml");
    std::fs::write(&f, GOOD).unwrap();
    assert_eq!(load_within(&f, Duration::from_secs(10)).unwrap(), ["limits-nav"]);
    // a link to a regular file is a regular file
    #[cfg(unix)]
    {
        let link = dir.path().join("link.toml");
        std::os::unix::fs::symlink(&f, &link).unwrap();
        assert_eq!(load_within(&link, Duration::from_secs(10)).unwrap(), ["limits-nav"]);
    }
}

#[test]
fn a_file_of_exactly_the_cap_is_read_and_one_byte_more_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("padded.toml");
    let pad = MAX_TASK_FILE_BYTES as usize - GOOD.len();
    std::fs::write(&f, format!("{GOOD}{}", "\n".repeat(pad))).unwrap();
    assert_eq!(load_within(&f, Duration::from_secs(10)).unwrap(), ["limits-nav"]);
    std::fs::write(&f, format!("{GOOD}{}", "\n".repeat(pad + 1))).unwrap();
    refused(&f, &format!("more than the limit of {MAX_TASK_FILE_BYTES} bytes"));
}

#[test]
fn a_sparse_file_over_the_cap_is_refused_quickly() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("huge.toml");
    let file = std::fs::File::create(&f).unwrap();
    file.set_len(2 << 30).unwrap(); // 2 GiB of holes: no disk, but a naive read costs gigabytes
    drop(file);
    refused(&f, "2147483648 bytes, more than the limit of");
}

#[test]
fn a_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("tasks.toml");
    std::fs::create_dir(&sub).unwrap();
    refused(&sub, "a folder");
}

#[cfg(unix)]
#[test]
fn dev_zero_is_refused() {
    refused(Path::new("/dev/zero"), "a device");
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("zero.toml");
    std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
    refused(&link, "a device");
}

#[cfg(unix)]
#[test]
fn a_fifo_is_refused_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("tasks.toml");
    let status = std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo runs");
    assert!(status.success(), "mkfifo failed");
    refused(&fifo, "a FIFO");
}
