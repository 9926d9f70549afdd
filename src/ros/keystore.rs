//! An SROS2 keystore for the pipeline: one CA, an enclave per node and one for tools that only
//! watch (`echo`), a signed governance that admits only authenticated participants and
//! encrypts discovery, liveliness and data, and signed permissions that let each node publish
//! exactly its own topics. The layout is `ros2 security create_keystore`'s, so ROS tools find
//! their way in it:
//!
//! ```text
//! KEYSTORE/public/ca.cert.pem            the CA (identity and permissions)
//! KEYSTORE/private/ca.key.pem            its key: keep it off the robots
//! KEYSTORE/enclaves/governance.{xml,p7s}
//! KEYSTORE/enclaves/cartpole/camera_sim/ cert.pem key.pem permissions.{xml,p7s} ...
//! ```

use std::path::Path;

use anyhow::{Context as _, Result, bail};
use openssl::asn1::Asn1Time;
use openssl::bn::BigNum;
use openssl::ec::{EcGroup, EcKey};
use openssl::hash::MessageDigest;
use openssl::nid::Nid;
use openssl::pkcs7::{Pkcs7, Pkcs7Flags};
use openssl::pkey::{PKey, Private};
use openssl::stack::Stack;
use openssl::x509::extension::{BasicConstraints, KeyUsage};
use openssl::x509::{X509, X509Name, X509NameBuilder};

use super::context::topics;
use super::security::enclave_path;

/// How long the certificates and permissions hold.
const VALID_DAYS: u32 = 3650;

/// One enclave: its name and the DDS topics (`rt/...`) it may publish and subscribe to.
#[derive(Debug, Clone, PartialEq)]
pub struct EnclavePolicy {
    pub enclave: String,
    pub publish: Vec<String>,
    pub subscribe: Vec<String>,
}

/// The pipeline's enclaves under `namespace` (`/cartpole` by default): each node's own topics,
/// plus what every ROS node uses (discovery info, rosout, parameter events, diagnostics, the
/// clock and its own parameter services).
pub fn pipeline_policies(namespace: &str) -> Result<Vec<EnclavePolicy>> {
    super::names::validate_namespace(namespace)?;
    let ns = namespace.trim_end_matches('/');
    let rt = |t: &str| format!("rt{ns}/{t}");
    let node = |role: &str, publish: Vec<String>, subscribe: Vec<String>| {
        let fqn = format!("{ns}/{role}");
        let mut p = vec![
            "ros_discovery_info".to_string(),
            "rt/rosout".into(),
            "rt/parameter_events".into(),
            "rt/diagnostics".into(),
            format!("rr{fqn}/*"),
        ];
        let mut s = vec![
            "ros_discovery_info".to_string(),
            "rt/parameter_events".into(),
            "rt/clock".into(),
            format!("rq{fqn}/*"),
        ];
        p.extend(publish);
        s.extend(subscribe);
        EnclavePolicy {
            enclave: fqn,
            publish: p,
            subscribe: s,
        }
    };
    Ok(vec![
        node(
            "camera_sim",
            vec![
                rt(topics::IMAGE),
                rt(topics::COMPRESSED_IMAGE),
                rt(topics::CAMERA_INFO),
                rt(topics::TRUE_STATE),
                rt(topics::APPLIED_ACTION),
                "rt/clock".into(),
            ],
            vec![rt(topics::ACTION)],
        ),
        node(
            "estimator",
            vec![rt(topics::ESTIMATED_STATE)],
            vec![
                rt(topics::IMAGE),
                rt(topics::COMPRESSED_IMAGE),
                rt(topics::CAMERA_INFO),
                rt(topics::APPLIED_ACTION),
            ],
        ),
        node(
            "controller",
            vec![rt(topics::ACTION)],
            // The true-state agent reads the sim's truth instead of the estimate.
            vec![rt(topics::ESTIMATED_STATE), rt(topics::TRUE_STATE)],
        ),
        // Monitoring, recording, the Foxglove bridge: read anything, publish nothing of ours.
        node("echo", vec![], vec!["rt/*".into()]),
    ])
}

/// The governance every enclave carries: no unauthenticated participant joins; discovery and
/// liveliness are encrypted, every RTPS message is signed, and every submessage of every topic
/// is encrypted whole, its payload with it (`metadata_protection_kind`).
///
/// Not payload-only encryption (`data_protection_kind ENCRYPT`, SROS2's default): with it,
/// RustDDS 0.15.1 failed to decrypt the payloads between its own participants (a lockstep
/// launch: 0 of 15 frames reached the estimator, 2,239 "ring ... Unspecified" errors, the same
/// with compressed frames). Submessage encryption keeps the data off the wire just the same; what
/// it lacks is payload encryption that survives a relay (a DDS routing or persistence service),
/// which this pipeline does not use.
pub fn governance_xml() -> String {
    r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains>
        <id_range><min>0</min><max>232</max></id_range>
      </domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>NONE</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"#
    .to_string()
}

/// One enclave's permissions: its certificate's subject may publish and subscribe to exactly
/// its topics, from `not_before` to `not_after` (`YYYY-MM-DDThh:mm:ss`, UTC); all else denied.
pub fn permissions_xml(policy: &EnclavePolicy, not_before: &str, not_after: &str) -> String {
    let topics = |list: &[String]| -> String {
        list.iter()
            .map(|t| format!("            <topic>{}</topic>\n", xml_escape(t)))
            .collect()
    };
    let rule = |tag: &str, list: &[String]| {
        if list.is_empty() {
            String::new()
        } else {
            format!(
                "        <{tag}>\n          <topics>\n{}          </topics>\n        </{tag}>\n",
                topics(list)
            )
        }
    };
    let name = xml_escape(&policy.enclave);
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{name}">
      <subject_name>CN={name}</subject_name>
      <validity>
        <not_before>{not_before}</not_before>
        <not_after>{not_after}</not_after>
      </validity>
      <allow_rule>
        <domains>
          <id_range><min>0</min><max>232</max></id_range>
        </domains>
{}{}      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"#,
        rule("publish", &policy.publish),
        rule("subscribe", &policy.subscribe),
    )
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `YYYY-MM-DDThh:mm:ss` (UTC) of a Unix time, as the permissions' validity wants it.
fn utc_datetime(unix: i64) -> String {
    let (days, secs) = (unix.div_euclid(86_400), unix.rem_euclid(86_400));
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

struct Ca {
    cert: X509,
    key: PKey<Private>,
}

fn p256_key() -> Result<PKey<Private>> {
    let group = EcGroup::from_curve_name(Nid::X9_62_PRIME256V1)?;
    Ok(PKey::from_ec_key(EcKey::generate(&group)?)?)
}

fn common_name(cn: &str) -> Result<X509Name> {
    let mut name = X509NameBuilder::new()?;
    name.append_entry_by_nid(Nid::COMMONNAME, cn)?;
    Ok(name.build())
}

/// A certificate for `key` named `cn`, signed by `issuer` (itself when `None`: the CA).
fn certificate(
    cn: &str,
    key: &PKey<Private>,
    issuer: Option<&Ca>,
    serial: u32,
    from_unix: i64,
) -> Result<X509> {
    let name = common_name(cn)?;
    let mut b = X509::builder()?;
    b.set_version(2)?;
    let serial = BigNum::from_u32(serial)?.to_asn1_integer()?;
    b.set_serial_number(&serial)?;
    b.set_subject_name(&name)?;
    b.set_issuer_name(issuer.map_or(&name, |ca| ca.cert.subject_name()))?;
    b.set_pubkey(key)?;
    let (not_before, not_after) = (
        Asn1Time::from_unix(from_unix)?,
        Asn1Time::days_from_now(VALID_DAYS)?,
    );
    b.set_not_before(&not_before)?;
    b.set_not_after(&not_after)?;
    match issuer {
        None => {
            b.append_extension(BasicConstraints::new().critical().ca().build()?)?;
            b.append_extension(
                // It signs the governance and permissions documents too (S/MIME).
                KeyUsage::new()
                    .critical()
                    .digital_signature()
                    .key_cert_sign()
                    .crl_sign()
                    .build()?,
            )?;
        }
        Some(_) => {
            b.append_extension(BasicConstraints::new().critical().build()?)?;
            b.append_extension(KeyUsage::new().critical().digital_signature().build()?)?;
        }
    }
    b.sign(issuer.map_or(key, |ca| &ca.key), MessageDigest::sha256())?;
    Ok(b.build())
}

/// `openssl smime -sign -text`: the document and its detached signature, S/MIME encoded.
fn smime_sign(ca: &Ca, document: &str) -> Result<Vec<u8>> {
    let flags = Pkcs7Flags::DETACHED | Pkcs7Flags::TEXT;
    let no_extra_certs = Stack::new()?;
    let signed = Pkcs7::sign(
        &ca.cert,
        &ca.key,
        &no_extra_certs,
        document.as_bytes(),
        flags,
    )?;
    Ok(signed.to_smime(document.as_bytes(), flags)?)
}

/// Writes `bytes` to `path`; a private key is created readable by its owner only (from its
/// first byte: it is never on disk with wider permissions).
fn write(path: &Path, bytes: &[u8], private: bool) -> Result<()> {
    let context = || format!("writing {}", path.display());
    if !private {
        return crate::atomic_file::write(path, bytes).with_context(context);
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut f = options.open(path).with_context(context)?;
    std::io::Write::write_all(&mut f, bytes).with_context(context)?;
    f.sync_all().with_context(context)
}

/// Makes a keystore in `dir` (which must be empty or new) with the enclaves of `policies`.
pub fn create(dir: &Path, policies: &[EnclavePolicy]) -> Result<()> {
    if dir.exists() && std::fs::read_dir(dir)?.next().is_some() {
        bail!(
            "{} is not empty: a keystore is made in a new directory (its CA key is its own)",
            dir.display()
        );
    }
    for sub in ["public", "private", "enclaves"] {
        std::fs::create_dir_all(dir.join(sub))?;
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_secs() as i64;
    // A day back: another host's clock may run a little behind this one's.
    let from = now - 86_400;
    let key = p256_key()?;
    let ca = Ca {
        cert: certificate("cartpole keystore CA", &key, None, 1, from)?,
        key,
    };
    let ca_pem = ca.cert.to_pem()?;
    write(&dir.join("public/ca.cert.pem"), &ca_pem, false)?;
    write(
        &dir.join("private/ca.key.pem"),
        &ca.key.private_key_to_pem_pkcs8()?,
        true,
    )?;
    let governance = governance_xml();
    let governance_p7s = smime_sign(&ca, &governance)?;
    write(
        &dir.join("enclaves/governance.xml"),
        governance.as_bytes(),
        false,
    )?;
    write(&dir.join("enclaves/governance.p7s"), &governance_p7s, false)?;
    let (not_before, not_after) = (
        utc_datetime(from),
        utc_datetime(now + i64::from(VALID_DAYS) * 86_400),
    );
    for (i, policy) in policies.iter().enumerate() {
        let enclave = enclave_path(dir, &policy.enclave);
        std::fs::create_dir_all(&enclave)?;
        let key = p256_key()?;
        let cert = certificate(&policy.enclave, &key, Some(&ca), 2 + i as u32, from)?;
        let permissions = permissions_xml(policy, &not_before, &not_after);
        write(&enclave.join("cert.pem"), &cert.to_pem()?, false)?;
        write(
            &enclave.join("key.pem"),
            &key.private_key_to_pem_pkcs8()?,
            true,
        )?;
        write(&enclave.join("identity_ca.cert.pem"), &ca_pem, false)?;
        write(&enclave.join("permissions_ca.cert.pem"), &ca_pem, false)?;
        write(&enclave.join("governance.p7s"), &governance_p7s, false)?;
        write(
            &enclave.join("permissions.xml"),
            permissions.as_bytes(),
            false,
        )?;
        write(
            &enclave.join("permissions.p7s"),
            &smime_sign(&ca, &permissions)?,
            false,
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::security::ENCLAVE_FILES;

    #[test]
    fn utc_datetimes_match_the_calendar() {
        assert_eq!(utc_datetime(0), "1970-01-01T00:00:00");
        assert_eq!(utc_datetime(951_782_400), "2000-02-29T00:00:00");
        assert_eq!(utc_datetime(1_797_771_626), "2026-12-20T13:00:26");
    }

    #[test]
    fn each_node_publishes_only_its_own_topics() {
        let p = pipeline_policies("/cartpole").unwrap();
        let find = |e: &str| p.iter().find(|x| x.enclave == e).unwrap();
        let publishers = |topic: &str| -> Vec<&str> {
            p.iter()
                .filter(|x| x.publish.iter().any(|t| t == topic))
                .map(|x| x.enclave.as_str())
                .collect()
        };
        assert_eq!(publishers("rt/cartpole/action"), ["/cartpole/controller"]);
        assert_eq!(
            publishers("rt/cartpole/estimated_state"),
            ["/cartpole/estimator"]
        );
        for t in ["image_raw", "camera_info", "true_state", "applied_action"] {
            assert_eq!(
                publishers(&format!("rt/cartpole/{t}")),
                ["/cartpole/camera_sim"]
            );
        }
        assert!(
            find("/cartpole/echo")
                .publish
                .iter()
                .all(|t| !t.starts_with("rt/cartpole"))
        );
        let rig = pipeline_policies("/rig2").unwrap();
        assert!(rig[0].publish.contains(&"rt/rig2/image_raw".to_string()));
        assert!(pipeline_policies("rig2").is_err());
    }

    #[test]
    fn a_keystore_has_every_enclave_file_signed_by_its_ca() {
        let dir = tempfile::tempdir().unwrap();
        let ks = dir.path().join("ks");
        let policies = pipeline_policies("/cartpole").unwrap();
        create(&ks, &policies).unwrap();
        let ca = X509::from_pem(&std::fs::read(ks.join("public/ca.cert.pem")).unwrap()).unwrap();
        for p in &policies {
            let enclave = enclave_path(&ks, &p.enclave);
            for f in ENCLAVE_FILES {
                assert!(enclave.join(f).is_file(), "{}/{f}", enclave.display());
            }
            let cert = X509::from_pem(&std::fs::read(enclave.join("cert.pem")).unwrap()).unwrap();
            assert!(cert.verify(&ca.public_key().unwrap()).unwrap());
            let cn = cert
                .subject_name()
                .entries_by_nid(Nid::COMMONNAME)
                .next()
                .unwrap();
            assert_eq!(cn.data().to_string().unwrap(), p.enclave);
            // The signed permissions verify against the CA and carry the document.
            let smime = std::fs::read(enclave.join("permissions.p7s")).unwrap();
            let (pkcs7, content) = Pkcs7::from_smime(&smime).unwrap();
            let mut store = openssl::x509::store::X509StoreBuilder::new().unwrap();
            store.add_cert(ca.clone()).unwrap();
            let mut out = Vec::new();
            pkcs7
                .verify(
                    &Stack::new().unwrap(),
                    &store.build(),
                    content.as_deref(),
                    Some(&mut out),
                    Pkcs7Flags::TEXT,
                )
                .unwrap();
            assert!(
                String::from_utf8(out)
                    .unwrap()
                    .contains(&format!("CN={}", p.enclave))
            );
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(ks.join("private/ca.key.pem"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o077, 0, "the CA key is readable by others");
        }
        assert!(
            create(&ks, &policies)
                .unwrap_err()
                .to_string()
                .contains("not empty")
        );
    }
}
