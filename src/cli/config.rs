//! `--config FILE.toml`: defaults for any subcommand's flags, one table per subcommand, e.g.
//!
//! ```toml
//! [collect]
//! samples = 50000
//! seed = 3
//! [train-estimator]
//! epochs = 20
//! ```
//!
//! Flags on the command line win over the file: the file's values are inserted just after the
//! subcommand's name, and clap keeps the last occurrence of a flag.

use std::ffi::OsString;
use std::path::Path;

use anyhow::{Context, Result, bail};

/// Finds `--config FILE` / `--config=FILE` in `args` (anywhere) and returns args with the
/// file's table for the subcommand expanded into flags.
pub fn expand_config(args: Vec<OsString>, subcommands: &[&str]) -> Result<Vec<OsString>> {
    let mut path = None;
    let mut rest = Vec::with_capacity(args.len());
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        let s = a.to_string_lossy();
        if s == "--config" {
            path = Some(it.next().context("--config needs a file")?);
        } else if let Some(p) = s.strip_prefix("--config=") {
            path = Some(p.into());
        } else {
            rest.push(a);
        }
    }
    let Some(path) = path else { return Ok(rest) };
    let path = Path::new(&path);
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config {}", path.display()))?;
    let table: toml::Table = text
        .parse()
        .with_context(|| format!("{} is not valid TOML", path.display()))?;
    // The subcommand is the first argument (after the program name) naming one; for `node X`
    // and `bench X` the table is "node.X" / "bench.X" or just "node".
    let Some(pos) = rest
        .iter()
        .position(|a| subcommands.contains(&a.to_string_lossy().as_ref()))
    else {
        return Ok(rest);
    };
    let name = rest[pos].to_string_lossy().to_string();
    let mut insert_at = pos + 1;
    let mut section = table.get(&name).cloned();
    if let (Some(toml::Value::Table(t)), Some(sub)) = (&section, rest.get(pos + 1)) {
        let sub = sub.to_string_lossy().to_string();
        if let Some(inner @ toml::Value::Table(_)) = t.get(&sub) {
            section = Some(inner.clone());
            insert_at = pos + 2;
        }
    }
    let Some(section) = section else {
        return Ok(rest);
    };
    let toml::Value::Table(section) = section else {
        bail!("[{name}] in {} must be a table", path.display());
    };
    let mut flags = Vec::new();
    for (key, value) in section {
        if matches!(value, toml::Value::Table(_)) {
            continue;
        }
        let flag = format!("--{}", key.replace('_', "-"));
        match value {
            toml::Value::Boolean(true) => flags.push(OsString::from(flag)),
            toml::Value::Boolean(false) => {}
            toml::Value::String(s) => flags.push(format!("{flag}={s}").into()),
            toml::Value::Array(items) => {
                let joined: Vec<String> = items.iter().map(scalar).collect::<Result<_>>()?;
                flags.push(format!("{flag}={}", joined.join(",")).into());
            }
            other => flags.push(format!("{flag}={}", scalar(&other)?).into()),
        }
    }
    rest.splice(insert_at..insert_at, flags);
    Ok(rest)
}

fn scalar(v: &toml::Value) -> Result<String> {
    Ok(match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => f.to_string(),
        toml::Value::Boolean(b) => b.to_string(),
        other => bail!("config value {other} is not a scalar"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_values_come_before_command_line_flags() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "[collect]\nsamples = 10\nseed = 3\nquiet = true\n").unwrap();
        let args: Vec<OsString> = [
            "cartpole",
            "--config",
            p.to_str().unwrap(),
            "collect",
            "--seed",
            "4",
        ]
        .iter()
        .map(OsString::from)
        .collect();
        let out = expand_config(args, &["collect"]).unwrap();
        let out: Vec<String> = out
            .iter()
            .map(|s| s.to_string_lossy().to_string())
            .collect();
        assert_eq!(
            out,
            [
                "cartpole",
                "collect",
                "--quiet",
                "--samples=10",
                "--seed=3",
                "--seed",
                "4"
            ]
        );
    }
}
