//! MCAP bags in rosbag2's layout: the `ros2` profile, one `ros2msg` schema per type (its full
//! definition), `cdr` messages as DDS carried them, log and publish times, channel metadata
//! `offered_qos_profiles` in rosbag2's YAML, zstd chunks. A path ending in `.mcap` is written as
//! that one file; any other path as a rosbag2 directory (`DIR/DIR_0.mcap` and `metadata.yaml`,
//! version 9, what `ros2 bag record` writes). Readers take either.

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

/// How a publisher offers a topic, as rosbag2 describes it (rmw's enum values: history 1 keep
/// last, reliability 1 reliable / 2 best effort, durability 2 volatile, liveliness 1 automatic;
/// unset durations are rmw's "infinite"): the list `metadata.yaml` v9 holds.
fn offered_qos_value(reliable: bool, depth: usize) -> serde_json::Value {
    let infinite = serde_json::json!({"sec": 2147483647u32, "nsec": 4294967295u32});
    serde_json::json!([{
        "history": 1, "depth": depth, "reliability": if reliable { 1 } else { 2 },
        "durability": 2, "deadline": infinite, "lifespan": infinite, "liveliness": 1,
        "liveliness_lease_duration": infinite, "avoid_ros_namespace_conventions": false,
    }])
}

/// History depth our publishers offer on a topic of this type (see `qos.rs`; all reliable).
fn our_depth(ty: RosType) -> usize {
    if ty.is_image() { 2 } else { 10 }
}

/// The QoS our publishers offer on a topic of this type, as the YAML string rosbag2 puts in
/// the channel metadata (JSON text, which is YAML).
pub fn our_offered_qos(ty: RosType) -> String {
    offered_qos_value(true, our_depth(ty)).to_string()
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
    /// The `.mcap` file.
    path: PathBuf,
    /// Where the bag is written until it is finished.
    part: PathBuf,
    /// The rosbag2 directory, when writing one.
    directory: Option<PathBuf>,
    schemas: HashMap<RosType, u16>,
    channels: HashMap<String, (u16, u32)>,
    pub topics: BTreeMap<String, TopicCount>,
    /// First and last log time (ns).
    span: Option<(u64, u64)>,
}

fn part_of(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".part");
    PathBuf::from(name)
}

impl BagWriter {
    /// A `.mcap` file, or a rosbag2 directory (which must not exist yet, as with `ros2 bag
    /// record`).
    pub fn create(path: &Path) -> Result<Self> {
        let directory = (path.extension().is_none_or(|e| e != "mcap")).then(|| path.to_path_buf());
        let file_path = match &directory {
            Some(dir) => {
                if dir.exists() {
                    bail!(
                        "{} exists already: a bag directory is never overwritten",
                        dir.display()
                    );
                }
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
                let name = dir
                    .file_name()
                    .ok_or_else(|| anyhow!("{} has no directory name", dir.display()))?;
                dir.join(format!("{}_0.mcap", name.to_string_lossy()))
            }
            None => {
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("cannot create {}", dir.display()))?;
                }
                path.to_path_buf()
            }
        };
        let path = file_path.as_path();
        // Written as NAME.mcap.part and renamed when finished: a bag under its own name is
        // always whole (after a crash the .part file holds what was recorded, unindexed).
        let part = part_of(path);
        let file =
            File::create(&part).with_context(|| format!("cannot create {}", part.display()))?;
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
            part,
            directory,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            topics: BTreeMap::new(),
            span: None,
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
        self.span = Some(match self.span {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        Ok(())
    }

    /// Writes the summary and index (and a directory's `metadata.yaml`); returns the size of
    /// the `.mcap` file in bytes.
    pub fn finish(mut self) -> Result<u64> {
        self.writer
            .finish()
            .with_context(|| format!("cannot finish {}", self.path.display()))?;
        let metadata = self
            .directory
            .clone()
            .map(|dir| (dir.join("metadata.yaml"), self.rosbag2_metadata()));
        let (part, path) = (self.part.clone(), self.path.clone());
        drop(self);
        std::fs::rename(&part, &path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        // The index last, once the file it names is in place. JSON is YAML (1.2): rosbag2's
        // yaml-cpp and rosbags read it as written.
        if let Some((yaml, metadata)) = metadata {
            crate::atomic_file::write(&yaml, serde_json::to_string_pretty(&metadata)? + "\n")
                .with_context(|| format!("cannot write {}", yaml.display()))?;
        }
        Ok(std::fs::metadata(&path)?.len())
    }

    /// rosbag2's `metadata.yaml`, version 9.
    fn rosbag2_metadata(&self) -> serde_json::Value {
        let (start, end) = self.span.unwrap_or((0, 0));
        let total: u64 = self.topics.values().map(|c| c.messages).sum();
        let file = self
            .path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let topics: Vec<serde_json::Value> = self
            .topics
            .iter()
            .map(|(name, c)| {
                let ty = RosType::parse(&c.ty).expect("declared from a RosType");
                serde_json::json!({
                    "topic_metadata": {
                        "name": name, "type": c.ty, "serialization_format": "cdr",
                        "offered_qos_profiles": offered_qos_value(true, our_depth(ty)),
                        "type_description_hash": "",
                    },
                    "message_count": c.messages,
                })
            })
            .collect();
        serde_json::json!({"rosbag2_bagfile_information": {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [file],
            "files": [{
                "path": file,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": end - start},
                "message_count": total,
            }],
            "custom_data": null,
            "ros_distro": "cartpole",
        }})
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

    /// The stamp of its leading `std_msgs/Header` (every type the pipeline uses starts with
    /// one), read without decoding the rest: cheap for a 720 kB frame.
    pub fn stamp(&self) -> Option<super::msgs::Time> {
        self.decode::<super::msgs::Header>().ok().map(|h| h.stamp)
    }

    pub fn decode<M: serde::de::DeserializeOwned>(&self) -> Result<M> {
        super::cdr::decode(&self.data)
            .with_context(|| format!("{} message on {}", self.schema, self.topic))
    }

    /// An image message, raw or compressed: its stamp and its pixels (or why they can't be
    /// had, e.g. a corrupt JPEG); Err when the message itself does not decode.
    pub fn image(
        &self,
    ) -> Result<(
        super::msgs::Time,
        std::result::Result<crate::vision::RgbImage, crate::vision::ImageError>,
    )> {
        use super::msgs::{CompressedImage, Image};
        Ok(match self.ty() {
            Some(RosType::Image) => {
                let i: Image = self.decode()?;
                (i.header.stamp, crate::vision::decode(&i.view()))
            }
            _ => {
                let c: CompressedImage = self.decode()?;
                (
                    c.header.stamp,
                    crate::vision::decode_compressed(&c.format, &c.data),
                )
            }
        })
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
    for_each_message(path, topics, |m| {
        out.push(m);
        Ok(())
    })?;
    out.sort_by_key(|m| m.log_time);
    Ok(out)
}

/// Calls `f` with each message of `topics` (all when empty) in file order, one at a time: a
/// long recording of raw frames is far larger decompressed than in memory's reach (10 minutes
/// of 600x400 frames are 13 GB). A bag written as it was received is in log-time order up to
/// the arrival order of the topics.
pub fn for_each_message(
    path: &Path,
    topics: &[String],
    mut f: impl FnMut(BagMessage) -> Result<()>,
) -> Result<()> {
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
            f(BagMessage {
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
            })?;
        }
    }
    Ok(())
}

/// Each topic of the bag that holds messages, with its type's schema name: from each file's
/// summary (its channel records and message counts, no message decompressed), else, for a file
/// without them (a recording cut short), from one pass over its messages.
pub fn topic_schemas(path: &Path) -> Result<Vec<(String, String)>> {
    let mut found: Vec<(String, String)> = Vec::new();
    let mut add = |topic: &str, schema: &str| {
        if !found.iter().any(|(t, _)| t == topic) {
            found.push((topic.to_string(), schema.to_string()));
        }
    };
    for file in bag_files(path)? {
        let bytes =
            std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?;
        match mcap::Summary::read(&bytes) {
            Ok(Some(mcap::Summary {
                stats: Some(stats),
                channels,
                ..
            })) => {
                let mut channels: Vec<_> = channels
                    .values()
                    .filter(|c| {
                        stats
                            .channel_message_counts
                            .get(&c.id)
                            .is_some_and(|&n| n > 0)
                    })
                    .collect();
                channels.sort_by_key(|c| c.id);
                for c in channels {
                    add(&c.topic, c.schema.as_ref().map_or("", |s| s.name.as_str()));
                }
            }
            _ => for_each_message(&file, &[], |m| {
                add(&m.topic, &m.schema);
                Ok(())
            })?,
        }
    }
    Ok(found)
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
        // A channel nobody published on: no topic of the bag's.
        w.add_topic(
            "/silent",
            RosType::CartPoleState,
            &our_offered_qos(RosType::CartPoleState),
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
        assert_eq!(back[4].stamp(), Some(Time { sec: 4, nanosec: 0 }));
        let from_summary = topic_schemas(&path).unwrap();
        assert_eq!(
            from_summary,
            [(
                "/a".to_string(),
                "cartpole_msgs/msg/CartPoleAction".to_string()
            )]
        );
        assert!(read_messages(&dir.path().join("missing.mcap"), &[]).is_err());

        // A rosbag2 directory: DIR/DIR_0.mcap and metadata.yaml; never overwritten.
        let bag_dir = dir.path().join("run");
        let mut w = BagWriter::create(&bag_dir).unwrap();
        w.add_topic(
            "/a",
            RosType::CartPoleAction,
            &our_offered_qos(RosType::CartPoleAction),
        )
        .unwrap();
        let msg = CartPoleAction::default();
        w.write("/a", 100, 100, &crate::ros::cdr::encode(&msg).unwrap())
            .unwrap();
        w.write("/a", 250, 250, &crate::ros::cdr::encode(&msg).unwrap())
            .unwrap();
        w.finish().unwrap();
        assert!(bag_dir.join("run_0.mcap").exists());
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(bag_dir.join("metadata.yaml")).unwrap())
                .unwrap();
        let info = &meta["rosbag2_bagfile_information"];
        assert_eq!(info["message_count"], 2);
        assert_eq!(info["duration"]["nanoseconds"], 150);
        assert_eq!(
            info["topics_with_message_count"][0]["topic_metadata"]["type"],
            "cartpole_msgs/msg/CartPoleAction"
        );
        assert_eq!(read_messages(&bag_dir, &["/a".into()]).unwrap().len(), 2);
        assert!(BagWriter::create(&bag_dir).is_err());
    }
}
