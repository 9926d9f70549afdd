//! MCAP bags in rosbag2's layout: the `ros2` profile, one `ros2msg` schema per type (its full
//! definition), `cdr` messages as DDS carried them, log and publish times, channel metadata
//! `offered_qos_profiles` in rosbag2's YAML, zstd chunks. Readers take a `.mcap` file or a
//! rosbag2 directory (every `.mcap` in it, as `ros2 bag record` and rosbags write them).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;

use super::types::RosType;

/// Chunks hold at least this much before they are compressed and written. rosbag2's default
/// (768 KiB) is smaller than one 600x400 rgb8 frame, and Jazzy's reader then fails on chunks
/// that hold one message larger than the chunk size (rosbag2#2040): ours always exceed a frame.
pub const CHUNK_BYTES: u64 = 4 << 20;

/// How a publisher offers a topic, in rosbag2's YAML (rmw's enum values: history 1 keep last,
/// reliability 1 reliable / 2 best effort, durability 2 volatile, liveliness 1 automatic;
/// unset durations are rmw's "infinite").
pub fn offered_qos_yaml(reliable: bool, depth: usize) -> String {
    let infinite = "\n    sec: 2147483647\n    nsec: 4294967295";
    format!(
        "- history: 1\n  depth: {depth}\n  reliability: {}\n  durability: 2\n  \
         deadline:{infinite}\n  lifespan:{infinite}\n  liveliness: 1\n  \
         liveliness_lease_duration:{infinite}\n  avoid_ros_namespace_conventions: false\n",
        if reliable { 1 } else { 2 }
    )
}

/// The QoS our publishers offer on a topic of this type (see `qos.rs`).
pub fn our_offered_qos(ty: RosType) -> String {
    match ty {
        RosType::Image | RosType::CompressedImage => offered_qos_yaml(true, 2),
        _ => offered_qos_yaml(true, 10),
    }
}

/// What a bag holds per topic.
#[derive(Debug, Clone, Default, Serialize, PartialEq, Eq)]
pub struct TopicCount {
    #[serde(rename = "type")]
    pub ty: String,
    pub messages: u64,
    pub bytes: u64,
}

/// Writes one bag; call [`BagWriter::finish`] to write the summary (without it the file has
/// its data but no index, which `mcap recover` repairs).
pub struct BagWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<RosType, u16>,
    channels: HashMap<String, (u16, u32)>,
    pub topics: BTreeMap<String, TopicCount>,
}

impl BagWriter {
    pub fn create(path: &Path) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("cartpole/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("cannot start the bag {}", path.display()))?;
        Ok(Self {
            writer,
            path: path.to_path_buf(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            topics: BTreeMap::new(),
        })
    }

    /// Declares a topic (once; later calls return the same channel).
    pub fn add_topic(&mut self, topic: &str, ty: RosType, offered_qos: &str) -> Result<()> {
        if self.channels.contains_key(topic) {
            return Ok(());
        }
        let schema = match self.schemas.get(&ty) {
            Some(&id) => id,
            None => {
                let id = self.writer.add_schema(
                    &ty.schema_name(),
                    "ros2msg",
                    ty.definition().as_bytes(),
                )?;
                self.schemas.insert(ty, id);
                id
            }
        };
        let metadata =
            BTreeMap::from([("offered_qos_profiles".to_string(), offered_qos.to_string())]);
        let id = self.writer.add_channel(schema, topic, "cdr", &metadata)?;
        self.channels.insert(topic.to_string(), (id, 0));
        self.topics.insert(
            topic.to_string(),
            TopicCount {
                ty: ty.schema_name(),
                ..Default::default()
            },
        );
        Ok(())
    }

    /// One serialized message (encapsulation header included) on a declared topic; times in
    /// nanoseconds since the epoch.
    pub fn write(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: u64,
        cdr: &[u8],
    ) -> Result<()> {
        let (channel_id, sequence) = self
            .channels
            .get_mut(topic)
            .ok_or_else(|| anyhow!("topic {topic} was not declared"))?;
        *sequence = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: *channel_id,
            sequence: *sequence,
            log_time,
            publish_time,
        };
        self.writer.write_to_known_channel(&header, cdr)?;
        let count = self
            .topics
            .get_mut(topic)
            .expect("declared with the channel");
        count.messages += 1;
        count.bytes += cdr.len() as u64;
        Ok(())
    }

    /// Writes the summary and index; returns the file's size in bytes.
    pub fn finish(mut self) -> Result<u64> {
        self.writer
            .finish()
            .with_context(|| format!("cannot finish {}", self.path.display()))?;
        drop(self.writer);
        Ok(std::fs::metadata(&self.path)?.len())
    }
}

/// One message read back.
#[derive(Debug, Clone)]
pub struct BagMessage {
    pub topic: String,
    /// The channel's schema name (`sensor_msgs/msg/Image`), empty when the channel has none.
    pub schema: String,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

impl BagMessage {
    pub fn ty(&self) -> Option<RosType> {
        RosType::parse(&self.schema)
    }

    pub fn decode<M: serde::de::DeserializeOwned>(&self) -> Result<M> {
        super::cdr::decode(&self.data)
            .with_context(|| format!("{} message on {}", self.schema, self.topic))
    }
}

/// The `.mcap` files of a bag: the file itself, or every `.mcap` in a rosbag2 directory (in
/// name order, which is rosbag2's split order).
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("cannot list {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!(
                "{} holds no .mcap file (a db3 bag? convert it with `ros2 bag convert`)",
                path.display()
            );
        }
        Ok(files)
    } else if path.exists() {
        Ok(vec![path.to_path_buf()])
    } else {
        bail!("no bag at {}", path.display())
    }
}

/// Every message of the bag on the given topics (all when `topics` is empty), in log-time
/// order (stable, so equal times keep file order).
pub fn read_messages(path: &Path, topics: &[String]) -> Result<Vec<BagMessage>> {
    let mut out = Vec::new();
    for file in bag_files(path)? {
        let bytes =
            std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?;
        let stream = mcap::MessageStream::new(&bytes)
            .with_context(|| format!("{} is not an MCAP file", file.display()))?;
        for msg in stream {
            let msg = msg.with_context(|| format!("corrupt MCAP data in {}", file.display()))?;
            if !topics.is_empty() && !topics.iter().any(|t| *t == msg.channel.topic) {
                continue;
            }
            out.push(BagMessage {
                topic: msg.channel.topic.clone(),
                schema: msg
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                log_time: msg.log_time,
                publish_time: msg.publish_time,
                data: msg.data.into_owned(),
            });
        }
    }
    out.sort_by_key(|m| m.log_time);
    Ok(out)
}

/// Topic, type and count of each channel in the bag (`cartpole bag info`'s table).
pub fn topic_counts(path: &Path) -> Result<BTreeMap<String, TopicCount>> {
    let mut out: BTreeMap<String, TopicCount> = BTreeMap::new();
    for m in read_messages(path, &[])? {
        let c = out.entry(m.topic.clone()).or_insert_with(|| TopicCount {
            ty: m.schema.clone(),
            ..Default::default()
        });
        c.messages += 1;
        c.bytes += m.data.len() as u64;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::{CartPoleAction, Header, Time};

    #[test]
    fn a_bag_reads_back_what_was_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = BagWriter::create(&path).unwrap();
        w.add_topic(
            "/a",
            RosType::CartPoleAction,
            &our_offered_qos(RosType::CartPoleAction),
        )
        .unwrap();
        for i in 0..5u64 {
            let msg = CartPoleAction {
                header: Header::new(Time {
                    sec: i as i32,
                    nanosec: 0,
                }),
                step: i,
                episode: 0,
                action: (i % 2) as u8,
            };
            w.write("/a", 10 + i, 5 + i, &crate::ros::cdr::encode(&msg).unwrap())
                .unwrap();
        }
        assert!(w.write("/b", 0, 0, &[]).is_err());
        assert!(w.finish().unwrap() > 0);
        let back = read_messages(&path, &[]).unwrap();
        assert_eq!(back.len(), 5);
        assert_eq!(back[3].schema, "cartpole_msgs/msg/CartPoleAction");
        assert_eq!((back[3].log_time, back[3].publish_time), (13, 8));
        assert_eq!(back[3].decode::<CartPoleAction>().unwrap().step, 3);
        assert_eq!(topic_counts(&path).unwrap()["/a"].messages, 5);
        // A directory bag reads the .mcap files inside.
        assert_eq!(read_messages(dir.path(), &["/a".into()]).unwrap().len(), 5);
        assert!(read_messages(&dir.path().join("missing.mcap"), &[]).is_err());
    }
}
