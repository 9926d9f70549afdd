//! A `.npy` header read and checked against the bytes that follow it, before any array is
//! allocated: a header may claim any shape, and a reader that trusts it allocates what it
//! claims. Fortran order is refused (the datasets are C order, as numpy writes by default).

use std::io::Read;

use anyhow::{Result, bail, ensure};

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// numpy caps its headers far below this; a larger one is not a header.
const MAX_HEADER_BYTES: usize = 1 << 20;

/// What a header says.
#[derive(Debug, PartialEq, Eq)]
pub struct NpyHeader {
    pub descr: String,
    pub shape: Vec<u64>,
    /// Bytes before the data: magic, version, length field and header.
    pub data_offset: u64,
}

impl NpyHeader {
    /// Bytes the data takes, if it fits in a u64.
    pub fn data_bytes(&self) -> Option<u64> {
        let item = item_size(&self.descr)?;
        self.shape
            .iter()
            .try_fold(item, |acc, &d| acc.checked_mul(d))
    }
}

/// `<f8` -> 8, `|u1` -> 1: the digits after the type letter.
fn item_size(descr: &str) -> Option<u64> {
    let digits = descr.trim_start_matches(['<', '>', '|', '=']).get(1..)?;
    digits.parse().ok().filter(|n| *n > 0)
}

/// Reads the header from the start of `r`.
pub fn read(r: &mut impl Read) -> Result<NpyHeader> {
    // Magic, major and minor version, then the header's length (2 bytes in version 1, else 4).
    let mut pre = [0u8; 8];
    r.read_exact(&mut pre)?;
    ensure!(&pre[..6] == MAGIC, "not a .npy file (no \\x93NUMPY magic)");
    let (len, len_bytes) = match pre[6] {
        1 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)?;
            (u16::from_le_bytes(b) as usize, 2)
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            r.read_exact(&mut b)?;
            (u32::from_le_bytes(b) as usize, 4)
        }
        v => bail!(".npy format version {v} is not one numpy writes (1, 2 or 3)"),
    };
    ensure!(len <= MAX_HEADER_BYTES, ".npy header claims {len} bytes");
    let mut text = vec![0u8; len];
    r.read_exact(&mut text)?;
    let text = String::from_utf8_lossy(&text);
    let descr = quoted_value(&text, "descr")
        .ok_or_else(|| anyhow::anyhow!("no 'descr' in the .npy header {text:?}"))?;
    let fortran = raw_value(&text, "fortran_order");
    if fortran.is_some_and(|v| v.starts_with("True")) {
        bail!(".npy array is in Fortran order; only C order is read");
    }
    let shape_text = raw_value(&text, "shape")
        .ok_or_else(|| anyhow::anyhow!("no 'shape' in the .npy header {text:?}"))?;
    let inner = shape_text
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| anyhow::anyhow!("unreadable shape {shape_text:?}"))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<u64>()
                .map_err(|_| anyhow::anyhow!("unreadable shape ({inner})"))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(NpyHeader {
        descr,
        shape,
        data_offset: (6 + 2 + len_bytes + len) as u64,
    })
}

fn raw_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))?;
    let rest = &header[at + key.len() + 2..];
    Some(rest.trim_start().strip_prefix(':')?.trim_start())
}

fn quoted_value(header: &str, key: &str) -> Option<String> {
    let v = raw_value(header, key)?;
    let quote = v.chars().next().filter(|c| *c == '\'' || *c == '"')?;
    Some(v[1..].split(quote).next()?.to_string())
}

/// Checks that a .npy of `total_bytes` bytes holds exactly the data its header claims.
pub fn check(r: &mut impl Read, total_bytes: u64) -> Result<NpyHeader> {
    let h = read(r)?;
    let want = h.data_bytes().ok_or_else(|| {
        anyhow::anyhow!("the header's shape {:?} of {} overflows", h.shape, h.descr)
    })?;
    let have = total_bytes.saturating_sub(h.data_offset);
    ensure!(
        have == want,
        "the header claims shape {:?} of {} ({want} bytes) but {have} bytes follow it",
        h.shape,
        h.descr
    );
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;
    use ndarray_npy::WriteNpyExt;

    fn npy(a: &Array2<f64>) -> Vec<u8> {
        let mut out = Vec::new();
        a.write_npy(&mut out).unwrap();
        out
    }

    #[test]
    fn a_numpy_header_is_read_and_matches_its_data() {
        let bytes = npy(&Array2::zeros((3, 4)));
        let h = check(&mut bytes.as_slice(), bytes.len() as u64).unwrap();
        assert_eq!(
            (h.descr.as_str(), h.shape.as_slice()),
            ("<f8", &[3u64, 4][..])
        );
        assert_eq!(h.data_offset + 96, bytes.len() as u64);
    }

    /// A version-1 .npy with this header dict and `data` bytes after it.
    fn forged(dict: &str, data: usize) -> Vec<u8> {
        let mut header = format!("{dict}\n").into_bytes();
        let mut out = MAGIC.to_vec();
        out.extend([1, 0]);
        out.extend((header.len() as u16).to_le_bytes());
        out.append(&mut header);
        out.extend(std::iter::repeat_n(0u8, data));
        out
    }

    #[test]
    fn a_header_claiming_more_than_the_file_holds_is_refused_before_allocation() {
        let ok = forged(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }",
            96,
        );
        assert_eq!(
            check(&mut ok.as_slice(), ok.len() as u64).unwrap().shape,
            [3, 4]
        );
        let claim = forged(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (9999999999999, 4), }",
            96,
        );
        let err = check(&mut claim.as_slice(), claim.len() as u64).unwrap_err();
        assert!(err.to_string().contains("9999999999999"), "{err}");
        let overflow = forged(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296, 9), }",
            0,
        );
        let err = check(&mut overflow.as_slice(), overflow.len() as u64).unwrap_err();
        assert!(err.to_string().contains("overflows"), "{err}");
    }

    #[test]
    fn fortran_order_truncation_and_other_files_are_refused() {
        let fortran = forged(
            "{'descr': '<f8', 'fortran_order': True, 'shape': (3, 4), }",
            96,
        );
        let err = check(&mut fortran.as_slice(), fortran.len() as u64).unwrap_err();
        assert!(err.to_string().contains("Fortran"), "{err}");
        let bytes = npy(&Array2::zeros((3, 4)));
        assert!(check(&mut &bytes[..bytes.len() - 8], bytes.len() as u64 - 8).is_err());
        assert!(check(&mut &b"PK\x03\x04rest"[..], 8).is_err());
    }
}
