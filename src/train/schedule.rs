/// The reference's step decay: lr halves every `halve_every` steps (the reference: every 10
/// epochs), never below `min`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LrSchedule {
    pub initial: f64,
    pub halve_every: u64,
    pub min: f64,
}

impl LrSchedule {
    pub fn at(&self, step: u64) -> f64 {
        let halvings = step / self.halve_every.max(1);
        (self.initial * 0.5f64.powi(halvings.min(64) as i32)).max(self.min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halves_and_floors() {
        let s = LrSchedule {
            initial: 1e-3,
            halve_every: 100,
            min: 1e-5,
        };
        assert_eq!(s.at(0), 1e-3);
        assert_eq!(s.at(99), 1e-3);
        assert_eq!(s.at(100), 5e-4);
        assert_eq!(s.at(250), 2.5e-4);
        assert_eq!(s.at(100_000), 1e-5);
    }
}
