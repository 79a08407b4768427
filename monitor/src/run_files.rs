//! Reading a run directory's CSV logs, for the commands that work from its files alone
//! (`plot`, `export`): a file that cannot be read or holds a bad value is bad input (exit 2)
//! naming the file.

use std::path::Path;

use lbcs::error::Failure;

/// Every row of the CSV log `name` in `dir`, its header skipped.
pub fn read_csv(dir: &Path, name: &str) -> Result<Vec<csv::StringRecord>, Failure> {
    let path = dir.join(name);
    let mut rd = csv::Reader::from_path(&path)
        .map_err(|e| Failure::bad_input(format!("error: cannot read `{}`: {e}", path.display())))?;
    rd.records().collect::<Result<Vec<_>, _>>().map_err(|e| {
        Failure::bad_input(format!(
            "error: `{}` is not a valid log: {e}",
            path.display()
        ))
    })
}

/// Column `i` of `rec`, a row of `file`, parsed.
pub fn field<T: std::str::FromStr>(
    rec: &csv::StringRecord,
    i: usize,
    file: &str,
) -> Result<T, Failure> {
    rec.get(i).and_then(|s| s.parse().ok()).ok_or_else(|| {
        Failure::bad_input(format!(
            "error: `{file}`: bad value in column {i} of row {:?}",
            rec
        ))
    })
}
