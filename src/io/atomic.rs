//! Atomic file writes: a temporary file beside the target, renamed into place. Every
//! temporary path is registered while it exists, so that an interrupt (SIGINT, SIGTERM)
//! removes what a killed write leaves (`remove_temporaries`, called by the binary's handler).

use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use crate::error::{Error, Result};

static TEMPORARIES: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh temporary path in `dir`: short (`.tmp-PID-N`), so that a target name as long as the
/// file system allows still has a temporary beside it. Registered until [`release`].
pub fn temporary_in(dir: &Path) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let p = dir.join(format!(".tmp-{}-{n}", std::process::id()));
    if let Ok(mut g) = TEMPORARIES.lock() {
        g.get_or_insert_with(HashSet::new).insert(p.clone());
    }
    p
}

/// A fresh temporary path in `dir` made by `make` (a file created, a directory made) while
/// the registry is locked, so that an interrupt's cleanup, which holds that lock until the
/// process exits, sees every temporary that exists and none appears after it.
fn temporary_made<T>(dir: &Path, make: impl FnOnce(&Path) -> std::io::Result<T>) -> std::io::Result<(PathBuf, T)> {
    let mut g = TEMPORARIES.lock().map_err(|_| std::io::Error::other("the temporary-file registry is poisoned"))?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let p = dir.join(format!(".tmp-{}-{n}", std::process::id()));
    let made = make(&p)?;
    g.get_or_insert_with(HashSet::new).insert(p.clone());
    Ok((p, made))
}

/// A fresh temporary file in `dir`, created and registered (see [`temporary_in`]).
pub fn temporary_file_in(dir: &Path) -> std::io::Result<(PathBuf, std::fs::File)> {
    temporary_made(dir, |p| std::fs::File::create(p))
}

/// A fresh temporary directory in `dir`, made and registered (see [`temporary_in`]); errors
/// name `dir`.
pub fn temporary_dir_in(dir: &Path) -> Result<PathBuf> {
    temporary_made(dir, |p| std::fs::create_dir(p)).map(|(p, ())| p).map_err(|e| Error::io(dir, e))
}

/// `p` is no longer a temporary (renamed into place or removed).
pub fn release(p: &Path) {
    if let Ok(mut g) = TEMPORARIES.lock() {
        if let Some(s) = g.as_mut() {
            s.remove(p);
        }
    }
}

/// Removes every registered temporary file or directory (an interrupt's cleanup); returns
/// how many there were.
pub fn remove_temporaries() -> usize {
    let all: Vec<PathBuf> = match TEMPORARIES.lock() {
        Ok(mut g) => g.take().map(|s| s.into_iter().collect()).unwrap_or_default(),
        Err(_) => return 0,
    };
    remove_paths(&all);
    all.len()
}

fn remove_paths<'a>(paths: impl IntoIterator<Item = &'a PathBuf>) {
    for p in paths {
        if p.is_dir() {
            let _ = std::fs::remove_dir_all(p);
        } else {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// An interrupt's cleanup: removes every registered temporary and keeps the registry locked,
/// so that no thread makes another before the process exits (call only on the way out).
pub fn remove_temporaries_for_exit() {
    let guard = match TEMPORARIES.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    };
    remove_paths(guard.iter().flatten());
    std::mem::forget(guard);
}

/// Writes `path` by filling a temporary file beside it and renaming it into place.
pub fn atomic_write(path: &Path, fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if path.file_name().is_none() {
        return Err(Error::invalid(path.display().to_string(), "not a file path"));
    }
    let (tmp, f) = temporary_file_in(dir).map_err(|e| Error::io(path, e))?;
    let res = (|| {
        let mut w = std::io::BufWriter::new(f);
        fill(&mut w)?;
        w.flush()?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    release(&tmp);
    res.map_err(|e| Error::io(path, e))
}

/// A fresh, registered temporary directory beside `out` (same file system, so that
/// [`commit_dir`] is a rename), for a command whose outputs appear all together or not at all.
pub fn temporary_dir_for(out: &Path) -> Result<PathBuf> {
    if out.file_name().is_none() {
        return Err(Error::invalid("out", format!("{} is not a directory name", out.display())));
    }
    let parent = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    if out.exists() && !is_replaceable(out) {
        return Err(Error::invalid(
            "out",
            format!(
                "{} exists and is not an earlier output of this command (no summary.json): not replaced",
                out.display()
            ),
        ));
    }
    temporary_dir_in(parent)
}

/// An empty directory, or one holding an earlier output (its summary.json).
fn is_replaceable(out: &Path) -> bool {
    out.is_dir()
        && (out.join("summary.json").is_file()
            || std::fs::read_dir(out).map(|mut d| d.next().is_none()).unwrap_or(false))
}

/// Moves the finished temporary directory `tmp` to `out`, replacing an earlier output there.
pub fn commit_dir(tmp: &Path, out: &Path) -> Result<()> {
    let res = (|| {
        if out.exists() {
            if !is_replaceable(out) {
                return Err(Error::invalid(
                    "out",
                    format!("{} appeared meanwhile and is not an earlier output", out.display()),
                ));
            }
            let old = temporary_in(tmp.parent().unwrap_or(Path::new(".")));
            std::fs::rename(out, &old).map_err(|e| Error::io(out, e))?;
            let r = std::fs::rename(tmp, out).map_err(|e| Error::io(out, e));
            if r.is_err() {
                let _ = std::fs::rename(&old, out);
            } else {
                let _ = std::fs::remove_dir_all(&old);
            }
            release(&old);
            return r;
        }
        std::fs::rename(tmp, out).map_err(|e| Error::io(out, e))
    })();
    if res.is_err() {
        discard_dir(tmp);
    }
    release(tmp);
    res
}

/// Runs `write` on a fresh hidden directory beside `out` and, when it succeeds, moves every
/// file it wrote into `out` (made if missing; same-named files replaced, others kept): a
/// multi-file command's outputs appear together or, on any error or interrupt, not at all.
pub fn staged<T>(out: &Path, write: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    if out.file_name().is_none() {
        return Err(Error::invalid("out", format!("{} is not a directory name", out.display())));
    }
    if out.exists() && !out.is_dir() {
        return Err(Error::invalid("out", format!("{} exists and is not a directory", out.display())));
    }
    let parent = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let tmp = temporary_dir_in(parent)?;
    let res = write(&tmp).and_then(|v| {
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        move_into(&tmp, out)?;
        Ok(v)
    });
    discard_dir(&tmp);
    res
}

/// Moves the entries of `from` into `to`: files and new directories by rename, directories
/// that exist in `to` entry by entry.
fn move_into(from: &Path, to: &Path) -> Result<()> {
    let entries = std::fs::read_dir(from).map_err(|e| Error::io(from, e))?;
    for e in entries {
        let e = e.map_err(|e| Error::io(from, e))?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if src.is_dir() && dst.is_dir() {
            move_into(&src, &dst)?;
        } else {
            if dst.is_dir() {
                std::fs::remove_dir_all(&dst).map_err(|e| Error::io(&dst, e))?;
            }
            std::fs::rename(&src, &dst).map_err(|e| Error::io(&dst, e))?;
        }
    }
    Ok(())
}

/// Removes an unfinished temporary directory.
pub fn discard_dir(tmp: &Path) {
    let _ = std::fs::remove_dir_all(tmp);
    release(tmp);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temporaries_are_short_and_an_interrupt_removes_what_is_left() {
        let dir = tempfile::tempdir().unwrap();
        let long = dir.path().join("x".repeat(250));
        atomic_write(&long, |w| w.write_all(b"ok")).unwrap();
        assert_eq!(std::fs::read(&long).unwrap(), b"ok");
        let left = temporary_in(dir.path());
        std::fs::write(&left, b"partial").unwrap();
        let d = temporary_in(dir.path());
        std::fs::create_dir(&d).unwrap();
        assert!(remove_temporaries() >= 2);
        assert!(!left.exists() && !d.exists());
        let names: Vec<String> =
            std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
        assert_eq!(names, vec!["x".repeat(250)]);
    }

    #[test]
    fn a_directory_output_replaces_an_earlier_one_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("mission");
        let t = temporary_dir_for(&out).unwrap();
        std::fs::write(t.join("summary.json"), b"1").unwrap();
        commit_dir(&t, &out).unwrap();
        assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), b"1");
        let t = temporary_dir_for(&out).unwrap();
        std::fs::write(t.join("summary.json"), b"2").unwrap();
        commit_dir(&t, &out).unwrap();
        assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), b"2");
        let other = dir.path().join("photos");
        std::fs::create_dir(&other).unwrap();
        std::fs::write(other.join("a.jpg"), b"x").unwrap();
        assert!(temporary_dir_for(&other).is_err());
        let t = temporary_dir_for(&out).unwrap();
        discard_dir(&t);
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left.len(), 2, "{left:?}");
    }
}
