//! A wgpu device for headless rendering (snapshots, benchmarks, tests).

use super::Render3dError;

/// A device and its queue, with the adapter it runs on.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: wgpu::AdapterInfo,
}

impl Gpu {
    /// Opens the preferred adapter, or the software fallback (Mesa's lavapipe on a machine
    /// without a GPU) when there is no other; no display is needed.
    pub fn headless() -> Result<Self, Render3dError> {
        // Vulkan/Metal/DX12 first (lavapipe is a Vulkan driver), GL only when those find none;
        // WGPU_BACKEND overrides.
        let tries = match wgpu::Backends::from_env() {
            Some(b) => vec![b],
            None => vec![wgpu::Backends::PRIMARY, wgpu::Backends::GL],
        };
        let mut failures = Vec::new();
        let mut found = None;
        'search: for backends in tries {
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
            desc.backends = backends;
            let instance = wgpu::Instance::new(desc);
            for fallback in [false, true] {
                let options = wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::HighPerformance,
                    force_fallback_adapter: fallback,
                    compatible_surface: None,
                    apply_limit_buckets: false,
                };
                match pollster::block_on(instance.request_adapter(&options)) {
                    Ok(a) => {
                        found = Some(a);
                        break 'search;
                    }
                    Err(e) => failures.push(format!("{backends:?}, fallback {fallback}: {e}")),
                }
            }
        }
        let adapter = found.ok_or_else(|| Render3dError::NoAdapter(failures.join("; ")))?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("geomvla render3d"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Render3dError::Device(format!("{} ({:?}): {e}", info.name, info.backend)))?;
        Ok(Self {
            device,
            queue,
            adapter: info,
        })
    }

    /// `name (backend)` of the adapter, for reports.
    pub fn describe(&self) -> String {
        format!("{} ({:?})", self.adapter.name, self.adapter.backend)
    }
}
