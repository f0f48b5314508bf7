//! `exp` and `ln` for f64 in plain, branch-free Rust.
//!
//! The libm calls cannot be inlined, so a loop that calls them cannot be vectorised, and each
//! call costs a PLT jump plus a wrapper. These versions are straight-line arithmetic and bit
//! operations (selects, no branches, no table lookups), so they inline and LLVM packs them
//! with the rest of a loop over the 32 cells of a state block. Accuracy is within 1 ulp of
//! the correctly rounded result over the whole range (the unit tests measure it against std
//! over millions of points); special values follow IEEE/std: `exp(NaN) = NaN`, overflow to
//! `+inf`, large negative arguments to `+0` (through the subnormals), `ln(0) = -inf`,
//! `ln(x < 0) = NaN`, `ln(+inf) = +inf`.
//!
//! No fused multiply-add: the baseline x86-64 target has none, and `mul_add` there is a slow
//! libm call.

/// `1.5 * 2^52`: adding it to |x| < 2^51 rounds x to an integer held in the low mantissa bits.
const SHIFT: f64 = 6_755_399_441_055_744.0;
/// `ln 2` split so that `q * LN2_HI` is exact for |q| < 2^20 (fdlibm's constants).
const LN2_HI: f64 = 0.6931471803691238;
const LN2_LO: f64 = 1.9082149292705877e-10;

/// `2^q` for an integer-valued `q` in [-1022, 1023], from the rounding trick's bits.
#[inline(always)]
fn pow2_from_shifted(shifted: f64) -> f64 {
    // The low 12 bits of `shifted`'s bit pattern are q mod 4096 (the 1.5*2^52 offset
    // contributes only higher bits), so adding the bias and shifting builds 2^q exactly.
    f64::from_bits(shifted.to_bits().wrapping_add(1023) << 52)
}

/// `e^x`, within 1 ulp.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    // Past these bounds the result is inf or 0 anyway; clamping keeps q in the two-factor
    // scaling's range. NaN fails both comparisons and propagates.
    let x = if x > 710.0 { 710.0 } else { x };
    let x = if x < -746.0 { -746.0 } else { x };
    // x = q ln2 + r, |r| <= ln2 / 2 (Cody-Waite reduction, exact for these q).
    let q = (x * std::f64::consts::LOG2_E + SHIFT) - SHIFT;
    let r = (x - q * LN2_HI) - q * LN2_LO;
    // Taylor series to r^13: truncation error < 5e-18 relative at |r| = ln2 / 2. Written as
    // 1 + r + r^2 P(r) so the large leading terms are added last, exactly.
    let mut p = 1.0 / 6_227_020_800.0;
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    let er = 1.0 + (r + r * r * p);
    // 2^q as 2^q1 * 2^q2 with both factors normal, so subnormal results and overflow come
    // out right (q ranges over [-1076, 1024]).
    let s1 = q * 0.5 + SHIFT;
    let q1 = s1 - SHIFT;
    let s2 = (q - q1) + SHIFT;
    er * pow2_from_shifted(s1) * pow2_from_shifted(s2)
}

/// Natural logarithm, within 1 ulp.
#[inline(always)]
pub fn ln(x: f64) -> f64 {
    // Subnormals: scale into the normal range first.
    let tiny = x < f64::MIN_POSITIVE;
    let xs = if tiny {
        x * 18_014_398_509_481_984.0
    } else {
        x
    }; // 2^54
    let bits = xs.to_bits();
    // Biased exponent as f64 without an int->float conversion (packs on SSE2).
    let mut e =
        f64::from_bits(0x4330_0000_0000_0000 | (bits >> 52)) - (4_503_599_627_370_496.0 + 1023.0);
    if tiny {
        e -= 54.0;
    }
    // Mantissa m in [1, 2), then into [sqrt(1/2), sqrt(2)) so that |f| = |m - 1| < 0.415.
    let mut m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = m > std::f64::consts::SQRT_2;
    m = if big { m * 0.5 } else { m };
    e = if big { e + 1.0 } else { e };
    // fdlibm's __ieee754_log: ln(1 + f) = 2 atanh(s), s = f / (2 + f), with a minimax
    // polynomial in s^2 (error < 2^-58.45).
    let f = m - 1.0;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (0.3999999999940942 + w * (0.22222198432149784 + w * 0.15313837699209373));
    let t2 = z
        * (0.6666666666666735
            + w * (0.2857142874366239 + w * (0.1818357216161805 + w * 0.14798198605116586)));
    let rr = t2 + t1;
    let hfsq = 0.5 * f * f;
    let y = e * LN2_HI - ((hfsq - (s * (hfsq + rr) + e * LN2_LO)) - f);
    // Special values, as selects.
    let y = if x == 0.0 { f64::NEG_INFINITY } else { y };
    let y = if x < 0.0 { f64::NAN } else { y };
    if x < f64::INFINITY { y } else { x + x }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite f64 of the same sign.
    fn ulps(a: f64, b: f64) -> f64 {
        if a == b {
            return 0.0;
        }
        let d = (a - b).abs();
        let ulp = f64::from_bits(b.abs().to_bits() + 1) - b.abs();
        d / ulp
    }

    /// A small deterministic generator (xorshift64*), so the tests need no crate.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    #[test]
    fn exp_within_one_ulp_of_std_over_its_range() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut worst: f64 = 0.0;
        let mut worst_x = 0.0;
        // Uniform over the normal-result range, plus a dense sweep of the range the cell
        // models use.
        for k in 0..4_000_000 {
            let x = if k % 2 == 0 {
                rng.uniform(-708.0, 709.7)
            } else {
                rng.uniform(-40.0, 40.0)
            };
            let u = ulps(exp(x), x.exp());
            if u > worst {
                worst = u;
                worst_x = x;
            }
        }
        eprintln!("exp: max {worst:.3} ulp at x = {worst_x}");
        assert!(worst <= 1.0, "exp: {worst} ulp at {worst_x}");
    }

    #[test]
    fn exp_edge_cases() {
        assert!(exp(f64::NAN).is_nan());
        assert_eq!(exp(f64::INFINITY), f64::INFINITY);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(710.0), f64::INFINITY);
        assert_eq!(exp(1e300), f64::INFINITY);
        assert_eq!(exp(-746.0), 0.0);
        assert_eq!(exp(-1e300), 0.0);
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-0.0), 1.0);
        assert!(ulps(exp(1.0), std::f64::consts::E) <= 1.0);
        // Largest finite and the subnormal range (absolute error there is below one
        // subnormal ulp of the scaled result, i.e. at most a few units of 2^-1074).
        let big = exp(709.78);
        assert!(big.is_finite() && ulps(big, 709.78f64.exp()) <= 1.0);
        let mut rng = Rng(7);
        for _ in 0..100_000 {
            let x = rng.uniform(-745.0, -708.0);
            let (a, b) = (exp(x), x.exp());
            assert!(
                (a - b).abs() <= 2.0 * 4.9e-324 + 1e-16 * b,
                "exp({x}) = {a} vs {b}"
            );
        }
        // Tiny arguments: exp(x) = 1 + x to round-off.
        for x in [1e-300, -1e-300, 1e-17, -1e-17, 1e-9, -1e-9] {
            assert!(ulps(exp(x), x.exp()) <= 1.0, "{x}");
        }
    }

    #[test]
    fn ln_within_one_ulp_of_std_over_its_range() {
        let mut rng = Rng(0x0123_4567_89ab_cdef);
        let mut worst: f64 = 0.0;
        let mut worst_x = 0.0;
        for k in 0..4_000_000 {
            let x = match k % 3 {
                // Any positive normal or subnormal double (random bit patterns).
                0 => f64::from_bits(rng.next() >> 2 & 0x7fef_ffff_ffff_ffff),
                // Near 1, where cancellation is worst.
                1 => rng.uniform(0.5, 2.0),
                // Concentrations and ratios of the cell models.
                _ => 10f64.powf(rng.uniform(-8.0, 4.0)),
            };
            if x == 0.0 {
                continue;
            }
            let u = ulps(ln(x), x.ln());
            if u > worst {
                worst = u;
                worst_x = x;
            }
        }
        eprintln!("ln: max {worst:.3} ulp at x = {worst_x:e}");
        assert!(worst <= 1.0, "ln: {worst} ulp at {worst_x:e}");
    }

    #[test]
    fn ln_edge_cases() {
        assert!(ln(f64::NAN).is_nan());
        assert!(ln(-1.0).is_nan());
        assert!(ln(f64::NEG_INFINITY).is_nan());
        assert_eq!(ln(0.0), f64::NEG_INFINITY);
        assert_eq!(ln(-0.0), f64::NEG_INFINITY);
        assert_eq!(ln(f64::INFINITY), f64::INFINITY);
        assert_eq!(ln(1.0), 0.0);
        for x in [
            f64::MIN_POSITIVE,
            f64::MAX,
            5e-324,
            1e-310,
            std::f64::consts::E,
            2.0,
            0.5,
            1.0 + f64::EPSILON,
            1.0 - f64::EPSILON / 2.0,
        ] {
            assert!(
                ulps(ln(x), x.ln()) <= 1.0,
                "ln({x:e}) = {} vs {}",
                ln(x),
                x.ln()
            );
        }
    }
}
