//! `lbcs-world sweep merge DIR… --out DIR`: the tables of a sweep's shards (run on one machine
//! each, say) as one `sweep.csv` and `sweep.png`. Only shards of one sweep merge: the same
//! identity in every `sweep.json`, the same shard count, each shard once.

use std::path::{Path, PathBuf};

use lbcs::error::{CommandResult, Failure, exit, io_failure};

use super::manifest::Manifest;
use super::table::{SWEEP_CSV, Table};

fn refuse(what: String, fix: &str) -> Failure {
    Failure::bad_input(format!("error: sweep merge: {what}\n  fix: {fix}"))
}

pub fn merge(dirs: &[PathBuf], out: &Path) -> CommandResult {
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if let Some(d) = dirs.iter().find(|d| same(d, out)) {
        return Err(refuse(
            format!("--out `{}` is one of the shards", d.display()),
            "merge into a directory of its own",
        ));
    }
    let parts = dirs
        .iter()
        .map(|d| {
            let m = Manifest::read(d)?.ok_or_else(|| {
                refuse(
                    format!("`{}` holds no sweep.json", d.display()),
                    "name the --out directories of the shards of one sweep",
                )
            })?;
            Ok((d.as_path(), m, Table::read(&d.join(SWEEP_CSV))?))
        })
        .collect::<Result<Vec<_>, Failure>>()?;
    check_one_sweep(&parts)?;
    let (first_dir, first, _) = &parts[0];
    if let Some(held) = Manifest::read(out)?
        && held.identity != first.identity
    {
        return Err(refuse(
            format!("`{}` holds another sweep's results", out.display()),
            "merge into an empty directory, or into this sweep's own",
        ));
    }
    let mut merged = Table::new(parts[0].2.header.clone());
    for (dir, _, table) in &parts {
        if table.header != merged.header {
            return Err(refuse(
                format!(
                    "the columns of `{}` are not those of `{}`",
                    dir.display(),
                    first_dir.display()
                ),
                "merge the shards of one sweep, written by one lbcs version",
            ));
        }
        for (index, row) in &table.rows {
            merged.rows.insert(*index, row.clone());
        }
    }
    std::fs::create_dir_all(out).map_err(|e| io_failure("create directory", out, e))?;
    let manifest = Manifest {
        shard: None,
        ..first.clone()
    };
    manifest.write(out)?;
    merged.write(&out.join(SWEEP_CSV))?;
    if let Err(f) = super::plot::draw(out, &manifest, &merged) {
        eprintln!("sweep merge: no plot: {}", f.message);
    }
    Ok(report(&merged, &manifest, out))
}

/// One identity, one shard count, each shard once.
fn check_one_sweep(parts: &[(&Path, Manifest, Table)]) -> Result<(), Failure> {
    let (first_dir, first, _) = &parts[0];
    let mut seen: Vec<(usize, &Path)> = Vec::new();
    for (dir, m, _) in parts {
        if m.identity != first.identity {
            return Err(refuse(
                format!(
                    "`{}` and `{}` are shards of different sweeps (identity {} and {})",
                    first_dir.display(),
                    dir.display(),
                    first.identity,
                    m.identity
                ),
                "merge the shards of one sweep: the same scenario, --set, --seeds and --chaos",
            ));
        }
        match (m.shard, first.shard) {
            // One whole sweep: its table again, and its plot redrawn.
            (None, None) if parts.len() == 1 => {}
            (Some(s), Some(f)) if s.count == f.count => {
                if let Some((_, other)) = seen.iter().find(|(i, _)| *i == s.index) {
                    return Err(refuse(
                        format!(
                            "`{}` and `{}` are both shard {}/{}",
                            other.display(),
                            dir.display(),
                            s.index,
                            s.count
                        ),
                        "name each shard's directory once",
                    ));
                }
                seen.push((s.index, dir));
            }
            _ => {
                return Err(refuse(
                    format!(
                        "`{}` is {} and `{}` {} of the sweep",
                        first_dir.display(),
                        first.share(),
                        dir.display(),
                        m.share()
                    ),
                    "merge the shards of one --shard I/N split, each once",
                ));
            }
        }
    }
    Ok(())
}

/// Says what the merged table holds; 0 when it is complete and every row a success.
fn report(t: &Table, m: &Manifest, out: &Path) -> i32 {
    let missing: Vec<String> = (0..m.points)
        .filter(|i| !t.rows.contains_key(i))
        .map(|i| i.to_string())
        .collect();
    let failed: Vec<String> = t
        .rows
        .values()
        .filter(|r| !t.row_ok(r))
        .map(|r| super::describe_failure(t, r, None))
        .collect();
    eprintln!(
        "sweep merge: {} of {} rows in {}",
        t.rows.len(),
        m.points,
        out.join(SWEEP_CSV).display()
    );
    if !missing.is_empty() {
        eprintln!(
            "sweep merge: rows missing (a shard not given, or not finished): {}",
            super::list(&missing)
        );
    }
    if !failed.is_empty() {
        eprintln!(
            "sweep merge: {} rows failed: {}",
            failed.len(),
            super::list(&failed)
        );
    }
    match missing.is_empty() && failed.is_empty() {
        true => exit::OK,
        false => exit::VERDICT_FAILED,
    }
}
