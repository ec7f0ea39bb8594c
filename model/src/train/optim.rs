//! AdamW with decoupled weight decay whose moments can be saved and restored, so that
//! `--resume` continues a run exactly (candle-nn's `AdamW` keeps its moments private), and
//! global-norm gradient clipping (candle has none).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Result, Tensor, Var};

/// AdamW hyper-parameters (the learning rate is passed per step by the schedule).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamWParams {
    /// First-moment decay `β₁`.
    pub beta1: f64,
    /// Second-moment decay `β₂`.
    pub beta2: f64,
    /// `ε` added to `√v̂`.
    pub eps: f64,
    /// Decoupled weight decay `λ` (applied as `θ ← θ·(1 − lr·λ)`).
    pub weight_decay: f64,
}

impl Default for AdamWParams {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// One optimised variable with its moments.
struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
}

/// AdamW over named variables.
pub struct AdamW {
    params: AdamWParams,
    slots: Vec<Slot>,
    /// Updates applied so far (the bias-correction step `t`).
    steps: u64,
}

impl AdamW {
    /// An optimiser over `vars` (name, variable), moments at zero.
    pub fn new(vars: Vec<(String, Var)>, params: AdamWParams) -> Result<Self> {
        let slots = vars
            .into_iter()
            .map(|(name, var)| {
                let z = var.as_tensor().zeros_like()?;
                Ok(Slot {
                    name,
                    m: z.clone(),
                    v: z,
                    var,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            params,
            slots,
            steps: 0,
        })
    }

    /// Updates applied so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The optimised variables, in order.
    pub fn vars(&self) -> impl Iterator<Item = (&str, &Var)> {
        self.slots.iter().map(|s| (s.name.as_str(), &s.var))
    }

    /// Number of optimised scalars.
    pub fn parameter_count(&self) -> usize {
        self.slots.iter().map(|s| s.var.elem_count()).sum()
    }

    /// One update with learning rate `lr` from `grads` (aligned with [`AdamW::vars`]). A
    /// variable with `None` (the loss did not reach it) is left unchanged, moments included,
    /// as PyTorch's AdamW steps only parameters that have a gradient.
    pub fn step(&mut self, grads: &[Option<Tensor>], lr: f64) -> Result<()> {
        if grads.len() != self.slots.len() {
            candle_core::bail!(
                "AdamW: {} gradients for {} variables",
                grads.len(),
                self.slots.len()
            );
        }
        self.steps += 1;
        let p = self.params;
        let t = self.steps as i32;
        let c1 = 1.0 - p.beta1.powi(t);
        let c2 = 1.0 - p.beta2.powi(t);
        for (slot, g) in self.slots.iter_mut().zip(grads) {
            let Some(g) = g.as_ref().map(Tensor::detach) else {
                continue;
            };
            let m = ((&slot.m * p.beta1)? + (&g * (1.0 - p.beta1))?)?;
            let v = ((&slot.v * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let update = ((&m / c1)? / ((&v / c2)?.sqrt()? + p.eps)?)?;
            let theta = slot.var.as_tensor();
            let decayed = (theta * (1.0 - lr * p.weight_decay))?;
            slot.var.set(&(decayed - (update * lr)?)?)?;
            slot.m = m;
            slot.v = v;
        }
        Ok(())
    }

    /// The moments as named tensors (`m.<name>`, `v.<name>`) and the step count.
    pub fn state(&self) -> (HashMap<String, Tensor>, u64) {
        let mut out = HashMap::with_capacity(2 * self.slots.len());
        for s in &self.slots {
            out.insert(format!("m.{}", s.name), s.m.clone());
            out.insert(format!("v.{}", s.name), s.v.clone());
        }
        (out, self.steps)
    }

    /// Restores moments saved by [`AdamW::state`]; every variable must have both moments
    /// with its own shape.
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, steps: u64) -> Result<()> {
        for s in &mut self.slots {
            for (key, dst) in [("m", &mut s.m), ("v", &mut s.v)] {
                let name = format!("{key}.{}", s.name);
                let t = tensors.get(&name).ok_or_else(|| {
                    candle_core::Error::Msg(format!("optimizer state has no tensor `{name}`"))
                })?;
                if t.shape() != s.var.shape() {
                    candle_core::bail!(
                        "optimizer state `{name}` is {:?}, the variable is {:?}",
                        t.shape(),
                        s.var.shape()
                    );
                }
                *dst = t.to_dtype(s.var.dtype())?.to_device(s.var.device())?;
            }
        }
        self.steps = steps;
        Ok(())
    }

    /// Writes the moments to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        candle_core::safetensors::save(&self.state().0, path)
    }
}

/// The global L2 norm of `grads` (as PyTorch's `clip_grad_norm_` computes it).
pub fn global_norm(grads: &[Option<Tensor>]) -> Result<f64> {
    let mut sum = 0f64;
    for g in grads.iter().flatten() {
        sum += g
            .to_dtype(DType::F64)?
            .sqr()?
            .sum_all()?
            .to_scalar::<f64>()?;
    }
    Ok(sum.sqrt())
}

/// Scales `grads` so that their global norm is at most `max_norm`; returns the norm before
/// clipping. A non-finite norm is an error (the step must not be applied).
pub fn clip_global_norm(grads: &mut [Option<Tensor>], max_norm: f64) -> Result<f64> {
    let norm = global_norm(grads)?;
    if !norm.is_finite() {
        candle_core::bail!("gradient norm is {norm}: the loss diverged");
    }
    if max_norm > 0.0 && norm > max_norm {
        let s = max_norm / (norm + 1e-6);
        for g in grads.iter_mut().flatten() {
            *g = (&*g * s)?;
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// One PyTorch `torch.optim.AdamW(lr=0.1, weight_decay=0.01)` step on θ = [1, -2] with
    /// gradient [0.5, 0.25] and a second with [−1, 2], computed by hand from its update rule.
    #[test]
    fn matches_the_adamw_update_rule_and_restores_exactly() -> Result<()> {
        let dev = Device::Cpu;
        let theta = Var::new(&[1.0f32, -2.0], &dev)?;
        let mut opt = AdamW::new(vec![("w".into(), theta.clone())], AdamWParams::default())?;
        let g1 = Tensor::new(&[0.5f32, 0.25], &dev)?;
        let g2 = Tensor::new(&[-1.0f32, 2.0], &dev)?;
        opt.step(&[Some(g1.clone())], 0.1)?;
        // After one step m̂ = g, v̂ = g², so the update is lr·sign(g) (up to ε), after decay.
        let want1 = [1.0 * (1.0 - 0.001) - 0.1, -2.0 * (1.0 - 0.001) - 0.1];
        let got = theta.as_tensor().to_vec1::<f32>()?;
        for (g, w) in got.iter().zip(want1) {
            assert!((*g as f64 - w).abs() < 1e-6, "{got:?} vs {want1:?}");
        }
        let (state, steps) = opt.state();
        let snapshot = theta.as_tensor().copy()?;
        opt.step(&[Some(g2.clone())], 0.1)?;
        let after_two = theta.as_tensor().to_vec1::<f32>()?;
        // Second step by hand.
        let (b1, b2) = (0.9f64, 0.999f64);
        for i in 0..2 {
            let (a, b) = ([0.5, 0.25][i], [-1.0, 2.0][i]);
            let m = b1 * (1.0 - b1) * a + (1.0 - b1) * b;
            let v = b2 * (1.0 - b2) * a * a + (1.0 - b2) * b * b;
            let upd = (m / (1.0 - b1 * b1)) / ((v / (1.0 - b2 * b2)).sqrt() + 1e-8);
            let want = want1[i] * (1.0 - 0.001) - 0.1 * upd;
            assert!((after_two[i] as f64 - want).abs() < 1e-5, "{after_two:?}");
        }
        // Restoring the saved state and repeating the second step gives the same weights.
        let theta2 = Var::from_tensor(&snapshot)?;
        let mut opt2 = AdamW::new(vec![("w".into(), theta2.clone())], AdamWParams::default())?;
        opt2.load_state(&state, steps)?;
        opt2.step(&[Some(g2)], 0.1)?;
        assert_eq!(theta2.as_tensor().to_vec1::<f32>()?, after_two);
        Ok(())
    }

    #[test]
    fn clipping_bounds_the_global_norm_and_refuses_nan() -> Result<()> {
        let dev = Device::Cpu;
        let mut g = vec![
            Some(Tensor::new(&[3.0f32], &dev)?),
            None,
            Some(Tensor::new(&[4.0f32], &dev)?),
        ];
        let n = clip_global_norm(&mut g, 1.0)?;
        assert!((n - 5.0).abs() < 1e-9);
        assert!((global_norm(&g)? - 1.0).abs() < 1e-5);
        let mut bad = vec![Some(Tensor::new(&[f32::NAN], &dev)?)];
        assert!(clip_global_norm(&mut bad, 1.0).is_err());
        Ok(())
    }
}
