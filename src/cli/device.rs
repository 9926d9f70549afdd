//! `--device`: the burn device, chosen once at the edge and passed down.

use anyhow::Result;
use burn::prelude::Device;

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
pub enum DeviceKind {
    /// burn's pure-Rust CPU backend.
    Flex,
    /// CUDA (build with `--features cuda`).
    Cuda,
    /// wgpu: Vulkan, Metal or DX12 (build with `--features wgpu`).
    Wgpu,
}

pub fn device(kind: DeviceKind) -> Result<Device> {
    match kind {
        DeviceKind::Flex => Ok(Device::flex()),
        #[cfg(feature = "cuda")]
        DeviceKind::Cuda => Ok(Device::cuda(0)),
        #[cfg(feature = "wgpu")]
        DeviceKind::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[allow(unreachable_patterns)]
        other => anyhow::bail!(
            "this build has no {other:?} backend: rebuild with `--features {}`",
            format!("{other:?}").to_lowercase()
        ),
    }
}
