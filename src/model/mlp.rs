use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// A shared per-row MLP (the 1x1 convolutions of the reference): Linear, then BN + ReLU on every
/// layer except, when `plain_last`, the last one.
#[derive(Module, Debug)]
pub struct Mlp {
    pub linears: Vec<Linear>,
    pub norms: Vec<BatchNorm>,
}

/// Batch-norm momentum of the reference (PyTorch convention: weight of the new batch).
pub const BN_MOMENTUM: f64 = 0.1;

impl Mlp {
    pub fn new(input: usize, widths: &[usize], plain_last: bool, device: &Device) -> Self {
        let mut linears = Vec::with_capacity(widths.len());
        let mut norms = Vec::new();
        let mut c = input;
        for (i, &w) in widths.iter().enumerate() {
            linears.push(LinearConfig::new(c, w).init(device));
            if !(plain_last && i + 1 == widths.len()) {
                norms.push(
                    BatchNormConfig::new(w)
                        .with_momentum(BN_MOMENTUM)
                        .init(device),
                );
            }
            c = w;
        }
        Self { linears, norms }
    }

    /// Re-initialises the last layer with N(0, std) weights and zero bias (the head's tiny init).
    pub fn with_small_last_layer(mut self, std: f64, device: &Device) -> Self {
        let last = self.linears.pop().expect("non-empty MLP");
        let [d_in, d_out] = last.weight.dims();
        self.linears.push(
            LinearConfig::new(d_in, d_out)
                .with_initializer(Initializer::Normal { mean: 0.0, std })
                .init(device)
                .load_bias_zero(device),
        );
        self
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.forward_from(x, 0)
    }

    /// Runs layers `start..`, where layer `start`'s linear part was already applied to `x`
    /// (the kNN stage computes it factored) — so it continues with that layer's BN + ReLU.
    pub fn forward_after_linear(&self, x: Tensor<2>) -> Tensor<2> {
        let x = self.activate(0, x);
        self.forward_from(x, 1)
    }

    fn forward_from(&self, mut x: Tensor<2>, start: usize) -> Tensor<2> {
        for i in start..self.linears.len() {
            x = self.linears[i].forward(x);
            x = self.activate(i, x);
        }
        x
    }

    fn activate(&self, i: usize, x: Tensor<2>) -> Tensor<2> {
        match self.norms.get(i) {
            Some(bn) => relu(bn.forward(x)),
            None => x,
        }
    }

    pub fn out_width(&self) -> usize {
        self.linears.last().map(|l| l.weight.dims()[1]).unwrap_or(0)
    }
}

trait ZeroBias {
    fn load_bias_zero(self, device: &Device) -> Self;
}

impl ZeroBias for Linear {
    fn load_bias_zero(mut self, device: &Device) -> Self {
        if let Some(b) = &self.bias {
            let [n] = b.dims();
            self.bias = Some(burn::module::Param::from_tensor(Tensor::zeros([n], device)));
        }
        self
    }
}
