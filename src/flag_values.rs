//! Comma-separated flag values of a fixed length: `--sizes 16,32,128,128`,
//! `--x-range=-2.4,2.4`.

use std::fmt::Display;
use std::str::FromStr;

/// Parses exactly `N` comma-separated values, naming the piece that does not parse.
pub fn parse<T: FromStr, const N: usize>(s: &str) -> Result<[T; N], String>
where
    T::Err: Display,
{
    let v: Vec<T> = s
        .split(',')
        .map(|p| p.trim().parse::<T>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let n = v.len();
    v.try_into()
        .map_err(|_| format!("expected {N} comma-separated numbers, got {n}"))
}

/// What a flag group parses to when no flag is given; `required` holds the flags that have no
/// default.
#[cfg(test)]
pub(crate) fn parsed_defaults<T: clap::Args + clap::FromArgMatches>(required: &[&str]) -> T {
    let command = T::augment_args(clap::Command::new("defaults"));
    let matches = command
        .try_get_matches_from(std::iter::once("defaults").chain(required.iter().copied()))
        .expect("the flags parse");
    T::from_arg_matches(&matches).expect("the flags make the config")
}

/// A config's `Default` is what its flags default to (compared as JSON, field by field).
#[cfg(test)]
pub(crate) fn assert_default_is_the_flags<T>(required: &[&str])
where
    T: clap::Args + clap::FromArgMatches + serde::Serialize + Default,
{
    assert_eq!(
        serde_json::to_value(parsed_defaults::<T>(required)).unwrap(),
        serde_json::to_value(T::default()).unwrap()
    );
}

#[cfg(test)]
mod tests {
    #[test]
    fn takes_exactly_n_values_and_names_the_bad_one() {
        assert_eq!(super::parse::<f64, 2>(" -2.4, 2.4"), Ok([-2.4, 2.4]));
        assert_eq!(
            super::parse::<f64, 2>("1,2,3"),
            Err("expected 2 comma-separated numbers, got 3".to_string())
        );
        assert!(
            super::parse::<usize, 2>("1,x")
                .unwrap_err()
                .contains("\"x\"")
        );
    }
}
