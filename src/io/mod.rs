//! Every file format the program reads or writes. Writers go through [`atomic_write`],
//! so a failed run leaves no partial file behind.

mod atomic;
pub mod flight_log;
pub mod image;
pub mod npy;
pub mod trajectory;

pub use atomic::{
    atomic_write, commit_dir, discard_dir, release, remove_temporaries, remove_temporaries_for_exit, staged,
    temporary_dir_for, temporary_dir_in, temporary_file_in, temporary_in,
};

/// Writes a CSV atomically with the `csv` crate (fields quoted where they need it): the
/// header, then one record per row.
pub fn write_csv<R, I>(path: &std::path::Path, header: &[&str], rows: R) -> crate::error::Result<()>
where
    R: IntoIterator<Item = I>,
    I: IntoIterator,
    I::Item: AsRef<[u8]>,
{
    atomic_write(path, |w| {
        let mut wr = csv::Writer::from_writer(w);
        wr.write_record(header)?;
        for r in rows {
            wr.write_record(r)?;
        }
        wr.flush()
    })
}

/// The files of `dir` whose names start with `prefix` and end with `suffix`, sorted by name
/// (the manifests of a dataset's shards, the per-map CSVs of benchmark shards); an error
/// naming `dir` when there are none, saying `what_makes_them`.
pub fn shard_files(
    dir: &std::path::Path,
    prefix: &str,
    suffix: &str,
    what_makes_them: &str,
) -> crate::error::Result<Vec<std::path::PathBuf>> {
    use crate::error::Error;
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(prefix) && n.ends_with(suffix))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::format(dir, format!("no {prefix}*{suffix} ({what_makes_them})")));
    }
    Ok(files)
}
