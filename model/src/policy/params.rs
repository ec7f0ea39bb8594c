//! Parameter counts per module without allocating the weights.

use std::collections::BTreeMap;
use std::sync::Mutex;

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};

use super::{GeomVla, PolicyError};
use crate::config::GeomVlaConfig;

/// Hands out zero-stride tensors of the requested shapes and records their sizes.
struct ShapeRecorder {
    sizes: Mutex<BTreeMap<String, usize>>,
}

impl SimpleBackend for ShapeRecorder {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.sizes
            .lock()
            .expect("recorder lock")
            .insert(name.to_string(), s.elem_count());
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("parameter counting cannot serve unshaped tensor {name}")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.sizes.lock().expect("recorder lock").contains_key(name)
    }
}

/// Parameters per top-level module (`florence2`, `trajectory`, `motion`, `action`, `joint`,
/// `objects`), in that order, for `cfg`; modules the configuration does not build are left out.
pub fn parameter_counts(cfg: &GeomVlaConfig) -> Result<Vec<(String, usize)>, PolicyError> {
    let recorder = ShapeRecorder {
        sizes: Mutex::new(BTreeMap::new()),
    };
    let recorder = std::sync::Arc::new(recorder);
    struct Shared(std::sync::Arc<ShapeRecorder>);
    impl SimpleBackend for Shared {
        fn get(
            &self,
            s: Shape,
            n: &str,
            h: Init,
            dt: DType,
            dev: &Device,
        ) -> candle_core::Result<Tensor> {
            self.0.get(s, n, h, dt, dev)
        }
        fn get_unchecked(&self, n: &str, dt: DType, dev: &Device) -> candle_core::Result<Tensor> {
            self.0.get_unchecked(n, dt, dev)
        }
        fn contains_tensor(&self, n: &str) -> bool {
            self.0.contains_tensor(n)
        }
    }
    let vb = VarBuilder::from_backend(Box::new(Shared(recorder.clone())), DType::F32, Device::Cpu);
    GeomVla::new(cfg, vb)?;
    let sizes = recorder.sizes.lock().expect("recorder lock");
    let mut out: Vec<(String, usize)> = Vec::new();
    for module in [
        "florence2",
        "trajectory",
        "motion",
        "action",
        "joint",
        "objects",
    ] {
        let prefix = format!("{module}.");
        let total: usize = sizes
            .iter()
            .filter(|(k, _)| k.starts_with(&prefix))
            .map(|(_, v)| v)
            .sum();
        if total > 0 {
            out.push((module.to_string(), total));
        }
    }
    Ok(out)
}
