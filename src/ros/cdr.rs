//! Serialized ROS 2 messages as bags and bridges carry them: a 4-byte encapsulation header
//! (`00 01 00 00` for plain CDR little endian, `00 00 00 00` big endian) and the plain CDR body,
//! exactly what DDS puts in a sample and what rosbag2 stores.

use anyhow::{Result, anyhow, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;

const CDR_LE: [u8; 4] = [0, 1, 0, 0];

/// The message as rosbag2 stores it (little endian).
pub fn encode<M: Serialize>(msg: &M) -> Result<Vec<u8>> {
    let body = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(msg)
        .map_err(|e| anyhow!("cannot serialize: {e:?}"))?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Either byte order, as the encapsulation header says.
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<M> {
    if bytes.len() < 4 {
        bail!(
            "serialized message of {} bytes has no encapsulation header",
            bytes.len()
        );
    }
    let body = &bytes[4..];
    let msg = match bytes[..2] {
        [0, 1] => cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(body),
        [0, 0] => cdr_encoding::from_bytes::<M, byteorder::BigEndian>(body),
        [a, b] => bail!("encapsulation {a:#04x}{b:02x} is not plain CDR (XCDR is not supported)"),
        _ => unreachable!("two bytes"),
    }
    .map_err(|e| anyhow!("malformed CDR: {e:?}"))?;
    Ok(msg.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::{CartPoleAction, Header, Time};

    #[test]
    fn round_trips_in_both_byte_orders() {
        let msg = CartPoleAction {
            header: Header::new(Time { sec: 7, nanosec: 9 }),
            step: 3,
            episode: 1,
            action: 1,
        };
        let le = encode(&msg).unwrap();
        assert_eq!(&le[..4], &CDR_LE);
        assert_eq!(decode::<CartPoleAction>(&le).unwrap(), msg);
        let mut be = vec![0, 0, 0, 0];
        be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&msg).unwrap());
        assert_eq!(decode::<CartPoleAction>(&be).unwrap(), msg);
        assert!(decode::<CartPoleAction>(&le[..10]).is_err());
        assert!(decode::<CartPoleAction>(&[0, 7, 0, 0, 1]).is_err());
    }
}
