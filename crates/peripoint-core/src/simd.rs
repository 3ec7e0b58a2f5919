//! `F64x8`: the 8 lanes of a bond slice (`crate::bonds::LANES`) as one vector value, so each
//! kernel over slices is written once. The build targets the host CPU, and the type maps to
//! what it has: one AVX-512 register, two AVX2 registers, or an array (other targets). A lane
//! mask is a byte, bit l for lane l, as the stores' intact bytes are.
//!
//! The operations round as IEEE arithmetic does on every target, with two exceptions that
//! differ by a few ulp between targets: `mul_add` is fused where the CPU has FMA, and
//! `inv_sqrt` is an estimate refined by Newton steps where a fast estimate exists (see there).
//! A run is still deterministic on a given machine, whatever its thread count.

use std::ops::{Add, Mul, Sub};

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
mod imp {
    use std::arch::x86_64::*;
    pub type Inner = __m512d;

    #[inline(always)]
    pub fn splat(v: f64) -> Inner {
        unsafe { _mm512_set1_pd(v) }
    }
    #[inline(always)]
    pub unsafe fn load(p: *const f64) -> Inner {
        _mm512_loadu_pd(p)
    }
    #[inline(always)]
    pub unsafe fn maskz_load(bits: u8, p: *const f64) -> Inner {
        _mm512_maskz_loadu_pd(bits, p)
    }
    #[inline(always)]
    pub unsafe fn store(a: Inner, p: *mut f64) {
        _mm512_storeu_pd(p, a)
    }
    #[inline(always)]
    pub unsafe fn mask_store(a: Inner, bits: u8, p: *mut f64) {
        _mm512_mask_storeu_pd(p, bits, a)
    }
    #[inline(always)]
    pub fn add(a: Inner, b: Inner) -> Inner {
        unsafe { _mm512_add_pd(a, b) }
    }
    #[inline(always)]
    pub fn sub(a: Inner, b: Inner) -> Inner {
        unsafe { _mm512_sub_pd(a, b) }
    }
    #[inline(always)]
    pub fn mul(a: Inner, b: Inner) -> Inner {
        unsafe { _mm512_mul_pd(a, b) }
    }
    #[inline(always)]
    pub fn mul_add(a: Inner, b: Inner, c: Inner) -> Inner {
        unsafe { _mm512_fmadd_pd(a, b, c) }
    }
    #[inline(always)]
    pub fn maskz_mul(bits: u8, a: Inner, b: Inner) -> Inner {
        unsafe { _mm512_maskz_mul_pd(bits, a, b) }
    }
    #[inline(always)]
    pub fn select(bits: u8, a: Inner, b: Inner) -> Inner {
        unsafe { _mm512_mask_blend_pd(bits, b, a) }
    }
    #[inline(always)]
    pub fn gt(a: Inner, b: Inner) -> u8 {
        unsafe { _mm512_cmp_pd_mask::<_CMP_GT_OQ>(a, b) }
    }
    #[inline(always)]
    pub fn ge(a: Inner, b: Inner) -> u8 {
        unsafe { _mm512_cmp_pd_mask::<_CMP_GE_OQ>(a, b) }
    }
    /// The 14-bit estimate of `vrsqrt14pd` and two Newton steps.
    #[inline(always)]
    pub fn inv_sqrt(x: Inner) -> Inner {
        unsafe {
            let half_x = _mm512_mul_pd(x, _mm512_set1_pd(0.5));
            let three_halves = _mm512_set1_pd(1.5);
            let mut y = _mm512_rsqrt14_pd(x);
            for _ in 0..2 {
                let t = _mm512_fnmadd_pd(half_x, _mm512_mul_pd(y, y), three_halves);
                y = _mm512_mul_pd(y, t);
            }
            y
        }
    }
    /// One register or an array already: no half is worth computing alone.
    pub const HALVES: bool = false;
    pub use crate::simd::array4::F64x4;
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    target_feature = "fma",
    not(target_feature = "avx512f")
))]
mod imp {
    use std::arch::x86_64::*;
    pub type Inner = [__m256d; 2];

    /// Every mask byte as 8 lanes of all ones (bit set) or zeros: two loads instead of five
    /// operations per use, and a slice touches few entries (most slots are fully intact).
    static LANE_MASKS: [[i64; 8]; 256] = {
        let mut t = [[0i64; 8]; 256];
        let mut b = 0;
        while b < 256 {
            let mut l = 0;
            while l < 8 {
                if b & (1 << l) != 0 {
                    t[b][l] = -1;
                }
                l += 1;
            }
            b += 1;
        }
        t
    };

    /// Lanes 4h..4h+4 of a mask byte as a vector mask (all ones where the bit is set).
    #[inline(always)]
    pub(super) fn lanes(bits: u8) -> [__m256i; 2] {
        unsafe {
            let p = LANE_MASKS.get_unchecked(bits as usize).as_ptr() as *const __m256i;
            [_mm256_loadu_si256(p), _mm256_loadu_si256(p.add(1))]
        }
    }
    #[inline(always)]
    fn each(a: Inner, b: Inner, f: impl Fn(__m256d, __m256d) -> __m256d) -> Inner {
        [f(a[0], b[0]), f(a[1], b[1])]
    }
    #[inline(always)]
    pub fn splat(v: f64) -> Inner {
        unsafe { [_mm256_set1_pd(v); 2] }
    }
    #[inline(always)]
    pub unsafe fn load(p: *const f64) -> Inner {
        [_mm256_loadu_pd(p), _mm256_loadu_pd(p.wrapping_add(4))]
    }
    /// `vmaskmovpd`: masked-off elements are not read (they never fault).
    #[inline(always)]
    pub unsafe fn maskz_load(bits: u8, p: *const f64) -> Inner {
        let m = lanes(bits);
        [
            _mm256_maskload_pd(p, m[0]),
            _mm256_maskload_pd(p.wrapping_add(4), m[1]),
        ]
    }
    #[inline(always)]
    pub unsafe fn store(a: Inner, p: *mut f64) {
        _mm256_storeu_pd(p, a[0]);
        _mm256_storeu_pd(p.add(4), a[1]);
    }
    /// `vmaskmovpd`: masked-off elements are not written.
    #[inline(always)]
    pub unsafe fn mask_store(a: Inner, bits: u8, p: *mut f64) {
        let m = lanes(bits);
        _mm256_maskstore_pd(p, m[0], a[0]);
        _mm256_maskstore_pd(p.wrapping_add(4), m[1], a[1]);
    }
    #[inline(always)]
    pub fn add(a: Inner, b: Inner) -> Inner {
        each(a, b, |x, y| unsafe { _mm256_add_pd(x, y) })
    }
    #[inline(always)]
    pub fn sub(a: Inner, b: Inner) -> Inner {
        each(a, b, |x, y| unsafe { _mm256_sub_pd(x, y) })
    }
    #[inline(always)]
    pub fn mul(a: Inner, b: Inner) -> Inner {
        each(a, b, |x, y| unsafe { _mm256_mul_pd(x, y) })
    }
    #[inline(always)]
    pub fn mul_add(a: Inner, b: Inner, c: Inner) -> Inner {
        unsafe {
            [
                _mm256_fmadd_pd(a[0], b[0], c[0]),
                _mm256_fmadd_pd(a[1], b[1], c[1]),
            ]
        }
    }
    #[inline(always)]
    pub fn maskz_mul(bits: u8, a: Inner, b: Inner) -> Inner {
        let m = lanes(bits);
        let p = mul(a, b);
        unsafe {
            [
                _mm256_and_pd(p[0], _mm256_castsi256_pd(m[0])),
                _mm256_and_pd(p[1], _mm256_castsi256_pd(m[1])),
            ]
        }
    }
    #[inline(always)]
    pub fn select(bits: u8, a: Inner, b: Inner) -> Inner {
        let m = lanes(bits);
        unsafe {
            [
                _mm256_blendv_pd(b[0], a[0], _mm256_castsi256_pd(m[0])),
                _mm256_blendv_pd(b[1], a[1], _mm256_castsi256_pd(m[1])),
            ]
        }
    }
    #[inline(always)]
    fn cmp<const OP: i32>(a: Inner, b: Inner) -> u8 {
        unsafe {
            let lo = _mm256_movemask_pd(_mm256_cmp_pd::<OP>(a[0], b[0]));
            let hi = _mm256_movemask_pd(_mm256_cmp_pd::<OP>(a[1], b[1]));
            (lo | (hi << 4)) as u8
        }
    }
    #[inline(always)]
    pub fn gt(a: Inner, b: Inner) -> u8 {
        cmp::<_CMP_GT_OQ>(a, b)
    }
    #[inline(always)]
    pub fn ge(a: Inner, b: Inner) -> u8 {
        cmp::<_CMP_GE_OQ>(a, b)
    }
    /// 1/sqrt(x) as a square root and a division: AVX2 has no double-precision estimate, and
    /// the single-precision `vrsqrtps` needs conversions and two or three Newton steps to reach
    /// double precision, which together cost no less than the exact square root and division.
    #[inline(always)]
    pub fn inv_sqrt(x: Inner) -> Inner {
        unsafe {
            let one = _mm256_set1_pd(1.0);
            [
                _mm256_div_pd(one, _mm256_sqrt_pd(x[0])),
                _mm256_div_pd(one, _mm256_sqrt_pd(x[1])),
            ]
        }
    }
    /// Half a slice: one of the two registers (`crate::simd::F64x4`).
    pub const HALVES: bool = true;
    pub use half::F64x4;

    pub mod half {
        use super::super::Lanes;
        use super::lanes;
        use std::arch::x86_64::*;
        use std::ops::{Add, Mul, Sub};

        #[derive(Clone, Copy)]
        pub struct F64x4(__m256d);

        impl Lanes for F64x4 {
            const N: usize = 4;
            #[inline(always)]
            fn splat(v: f64) -> Self {
                F64x4(unsafe { _mm256_set1_pd(v) })
            }
            #[inline(always)]
            unsafe fn load(p: *const f64) -> Self {
                F64x4(_mm256_loadu_pd(p))
            }
            #[inline(always)]
            unsafe fn maskz_load(bits: u8, p: *const f64) -> Self {
                F64x4(_mm256_maskload_pd(p, lanes(bits & 0x0f)[0]))
            }
            #[inline(always)]
            fn mul_add(self, b: Self, c: Self) -> Self {
                F64x4(unsafe { _mm256_fmadd_pd(self.0, b.0, c.0) })
            }
            #[inline(always)]
            fn maskz_mul(self, bits: u8, b: Self) -> Self {
                let m = lanes(bits & 0x0f)[0];
                unsafe {
                    F64x4(_mm256_and_pd(
                        _mm256_mul_pd(self.0, b.0),
                        _mm256_castsi256_pd(m),
                    ))
                }
            }
            #[inline(always)]
            fn gt(self, b: Self) -> u8 {
                unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(self.0, b.0)) as u8 }
            }
            #[inline(always)]
            fn ge(self, b: Self) -> u8 {
                unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(self.0, b.0)) as u8 }
            }
            #[inline(always)]
            fn inv_sqrt(self) -> Self {
                unsafe { F64x4(_mm256_div_pd(_mm256_set1_pd(1.0), _mm256_sqrt_pd(self.0))) }
            }
            #[inline(always)]
            fn write_to(self, out: &mut [f64; 8]) {
                unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) }
            }
        }

        impl Add for F64x4 {
            type Output = Self;
            #[inline(always)]
            fn add(self, b: Self) -> Self {
                F64x4(unsafe { _mm256_add_pd(self.0, b.0) })
            }
        }
        impl Sub for F64x4 {
            type Output = Self;
            #[inline(always)]
            fn sub(self, b: Self) -> Self {
                F64x4(unsafe { _mm256_sub_pd(self.0, b.0) })
            }
        }
        impl Mul for F64x4 {
            type Output = Self;
            #[inline(always)]
            fn mul(self, b: Self) -> Self {
                F64x4(unsafe { _mm256_mul_pd(self.0, b.0) })
            }
        }
    }
}

#[cfg(not(all(
    target_arch = "x86_64",
    any(
        target_feature = "avx512f",
        all(target_feature = "avx2", target_feature = "fma")
    )
)))]
mod imp {
    use crate::bonds::LANES;
    pub type Inner = [f64; LANES];

    #[inline(always)]
    fn each(a: Inner, b: Inner, f: impl Fn(f64, f64) -> f64) -> Inner {
        std::array::from_fn(|l| f(a[l], b[l]))
    }
    #[inline(always)]
    fn mask(a: Inner, b: Inner, f: impl Fn(f64, f64) -> bool) -> u8 {
        (0..LANES).fold(0, |m, l| m | ((f(a[l], b[l]) as u8) << l))
    }
    #[inline(always)]
    pub fn splat(v: f64) -> Inner {
        [v; LANES]
    }
    #[inline(always)]
    pub unsafe fn load(p: *const f64) -> Inner {
        std::array::from_fn(|l| *p.add(l))
    }
    #[inline(always)]
    pub unsafe fn maskz_load(bits: u8, p: *const f64) -> Inner {
        std::array::from_fn(|l| {
            if bits & (1 << l) != 0 {
                *p.wrapping_add(l)
            } else {
                0.0
            }
        })
    }
    #[inline(always)]
    pub unsafe fn store(a: Inner, p: *mut f64) {
        for (l, v) in a.into_iter().enumerate() {
            *p.add(l) = v;
        }
    }
    #[inline(always)]
    pub unsafe fn mask_store(a: Inner, bits: u8, p: *mut f64) {
        for (l, v) in a.into_iter().enumerate() {
            if bits & (1 << l) != 0 {
                *p.wrapping_add(l) = v;
            }
        }
    }
    #[inline(always)]
    pub fn add(a: Inner, b: Inner) -> Inner {
        each(a, b, |x, y| x + y)
    }
    #[inline(always)]
    pub fn sub(a: Inner, b: Inner) -> Inner {
        each(a, b, |x, y| x - y)
    }
    #[inline(always)]
    pub fn mul(a: Inner, b: Inner) -> Inner {
        each(a, b, |x, y| x * y)
    }
    #[inline(always)]
    pub fn mul_add(a: Inner, b: Inner, c: Inner) -> Inner {
        // Fused only where the CPU does it in one instruction (a call to fma() otherwise).
        if cfg!(target_feature = "fma") {
            std::array::from_fn(|l| a[l].mul_add(b[l], c[l]))
        } else {
            std::array::from_fn(|l| a[l] * b[l] + c[l])
        }
    }
    #[inline(always)]
    pub fn maskz_mul(bits: u8, a: Inner, b: Inner) -> Inner {
        std::array::from_fn(|l| {
            if bits & (1 << l) != 0 {
                a[l] * b[l]
            } else {
                0.0
            }
        })
    }
    #[inline(always)]
    pub fn select(bits: u8, a: Inner, b: Inner) -> Inner {
        std::array::from_fn(|l| if bits & (1 << l) != 0 { a[l] } else { b[l] })
    }
    #[inline(always)]
    pub fn gt(a: Inner, b: Inner) -> u8 {
        mask(a, b, |x, y| x > y)
    }
    #[inline(always)]
    pub fn ge(a: Inner, b: Inner) -> u8 {
        mask(a, b, |x, y| x >= y)
    }
    #[inline(always)]
    pub fn inv_sqrt(x: Inner) -> Inner {
        std::array::from_fn(|l| 1.0 / x[l].sqrt())
    }
    /// One register or an array already: no half is worth computing alone.
    pub const HALVES: bool = false;
    pub use crate::simd::array4::F64x4;
}

/// 8 doubles, one per lane of a slice.
#[derive(Clone, Copy)]
pub struct F64x8(imp::Inner);

/// What the stencil kernel needs of a vector of lanes (`crate::pd`): `F64x8`, the 8 lanes of a
/// slice, and with AVX2 `F64x4`, half of them.
pub trait Lanes: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> {
    /// Lanes held.
    const N: usize;
    fn splat(v: f64) -> Self;
    /// # Safety
    /// As for `F64x8::load`, for N lanes.
    unsafe fn load(p: *const f64) -> Self;
    /// # Safety
    /// As for `F64x8::maskz_load`, for N lanes.
    unsafe fn maskz_load(bits: u8, p: *const f64) -> Self;
    fn mul_add(self, b: Self, c: Self) -> Self;
    fn maskz_mul(self, bits: u8, b: Self) -> Self;
    fn gt(self, b: Self) -> u8;
    fn ge(self, b: Self) -> u8;
    fn inv_sqrt(self) -> Self;
    /// The lanes into out[..N].
    fn write_to(self, out: &mut [f64; 8]);
}

impl Lanes for F64x8 {
    const N: usize = 8;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F64x8::splat(v)
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        F64x8::load(p)
    }
    #[inline(always)]
    unsafe fn maskz_load(bits: u8, p: *const f64) -> Self {
        F64x8::maskz_load(bits, p)
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        F64x8::mul_add(self, b, c)
    }
    #[inline(always)]
    fn maskz_mul(self, bits: u8, b: Self) -> Self {
        F64x8::maskz_mul(self, bits, b)
    }
    #[inline(always)]
    fn gt(self, b: Self) -> u8 {
        F64x8::gt(self, b)
    }
    #[inline(always)]
    fn ge(self, b: Self) -> u8 {
        F64x8::ge(self, b)
    }
    #[inline(always)]
    fn inv_sqrt(self) -> Self {
        F64x8::inv_sqrt(self)
    }
    #[inline(always)]
    fn write_to(self, out: &mut [f64; 8]) {
        *out = self.to_array();
    }
}

/// Half a slice (4 lanes) where `F64x8` is two AVX2 registers: one of them, with the same
/// instructions, so a lane gets the same bits as in the whole vector. A slice whose PD lanes
/// all sit in one half (the edge of the PD zone) then costs half as much (`crate::pd`). On
/// other targets F64x8 is one register or an array, a half would save nothing, and `half_of`
/// never picks one (the type is an array there, for the callers to compile).
pub use imp::F64x4;

/// Where the vector kernels may run on half a slice: the first lane of the half (0 or 4) that
/// holds every lane of `lanes`, with AVX2; None when no half does, or on other targets.
#[inline(always)]
pub fn half_of(lanes: u8) -> Option<usize> {
    if !imp::HALVES || lanes == 0 {
        None
    } else if lanes & 0xf0 == 0 {
        Some(0)
    } else if lanes & 0x0f == 0 {
        Some(4)
    } else {
        None
    }
}

#[allow(dead_code)] // unused where F64x4 is an AVX2 register
mod array4 {
    use super::Lanes;
    use std::ops::{Add, Mul, Sub};

    /// 4 lanes as an array: `F64x4` where a half would save nothing (`half_of` never picks it).
    #[derive(Clone, Copy)]
    pub struct F64x4([f64; 4]);

    impl F64x4 {
        #[inline(always)]
        fn each(self, b: Self, f: impl Fn(f64, f64) -> f64) -> Self {
            F64x4(std::array::from_fn(|l| f(self.0[l], b.0[l])))
        }
        #[inline(always)]
        fn mask(self, b: Self, f: impl Fn(f64, f64) -> bool) -> u8 {
            (0..4).fold(0, |m, l| m | ((f(self.0[l], b.0[l]) as u8) << l))
        }
    }

    impl Lanes for F64x4 {
        const N: usize = 4;
        fn splat(v: f64) -> Self {
            F64x4([v; 4])
        }
        unsafe fn load(p: *const f64) -> Self {
            F64x4(std::array::from_fn(|l| *p.add(l)))
        }
        unsafe fn maskz_load(bits: u8, p: *const f64) -> Self {
            F64x4(std::array::from_fn(|l| {
                if bits & (1 << l) != 0 {
                    *p.wrapping_add(l)
                } else {
                    0.0
                }
            }))
        }
        fn mul_add(self, b: Self, c: Self) -> Self {
            // As F64x8 does here: fused only where the CPU has FMA.
            F64x4(std::array::from_fn(|l| {
                if cfg!(target_feature = "fma") {
                    self.0[l].mul_add(b.0[l], c.0[l])
                } else {
                    self.0[l] * b.0[l] + c.0[l]
                }
            }))
        }
        fn maskz_mul(self, bits: u8, b: Self) -> Self {
            F64x4(std::array::from_fn(|l| {
                if bits & (1 << l) != 0 {
                    self.0[l] * b.0[l]
                } else {
                    0.0
                }
            }))
        }
        fn gt(self, b: Self) -> u8 {
            self.mask(b, |x, y| x > y)
        }
        fn ge(self, b: Self) -> u8 {
            self.mask(b, |x, y| x >= y)
        }
        fn inv_sqrt(self) -> Self {
            F64x4(self.0.map(|x| 1.0 / x.sqrt()))
        }
        fn write_to(self, out: &mut [f64; 8]) {
            out[..4].copy_from_slice(&self.0);
        }
    }

    impl Add for F64x4 {
        type Output = Self;
        fn add(self, b: Self) -> Self {
            self.each(b, |x, y| x + y)
        }
    }
    impl Sub for F64x4 {
        type Output = Self;
        fn sub(self, b: Self) -> Self {
            self.each(b, |x, y| x - y)
        }
    }
    impl Mul for F64x4 {
        type Output = Self;
        fn mul(self, b: Self) -> Self {
            self.each(b, |x, y| x * y)
        }
    }
}

impl F64x8 {
    #[inline(always)]
    pub fn splat(v: f64) -> Self {
        F64x8(imp::splat(v))
    }
    #[inline(always)]
    pub fn zero() -> Self {
        Self::splat(0.0)
    }
    /// # Safety
    /// p..p+8 must be readable.
    #[inline(always)]
    pub unsafe fn load(p: *const f64) -> Self {
        F64x8(imp::load(p))
    }
    /// Lanes in `bits` read p[l], the others are 0 and read nothing.
    ///
    /// # Safety
    /// p + l must be readable for every lane l in `bits`.
    #[inline(always)]
    pub unsafe fn maskz_load(bits: u8, p: *const f64) -> Self {
        F64x8(imp::maskz_load(bits, p))
    }
    /// # Safety
    /// p..p+8 must be writable.
    #[inline(always)]
    pub unsafe fn store(self, p: *mut f64) {
        imp::store(self.0, p)
    }
    /// Lanes in `bits` write p[l], the others write nothing.
    ///
    /// # Safety
    /// p + l must be writable for every lane l in `bits`.
    #[inline(always)]
    pub unsafe fn mask_store(self, bits: u8, p: *mut f64) {
        imp::mask_store(self.0, bits, p)
    }
    #[inline(always)]
    pub fn from_array(a: [f64; 8]) -> Self {
        // SAFETY: a holds 8 doubles.
        unsafe { Self::load(a.as_ptr()) }
    }
    #[inline(always)]
    pub fn to_array(self) -> [f64; 8] {
        let mut a = [0.0; 8];
        // SAFETY: a holds 8 doubles.
        unsafe { self.store(a.as_mut_ptr()) };
        a
    }
    /// self * b + c, fused where the CPU has FMA.
    #[inline(always)]
    pub fn mul_add(self, b: Self, c: Self) -> Self {
        F64x8(imp::mul_add(self.0, b.0, c.0))
    }
    /// self * b in the lanes of `bits`, 0 in the others.
    #[inline(always)]
    pub fn maskz_mul(self, bits: u8, b: Self) -> Self {
        F64x8(imp::maskz_mul(bits, self.0, b.0))
    }
    /// self in the lanes of `bits`, b in the others.
    #[inline(always)]
    pub fn select(self, bits: u8, b: Self) -> Self {
        F64x8(imp::select(bits, self.0, b.0))
    }
    /// The lanes where self > b (false where either is NaN).
    #[inline(always)]
    pub fn gt(self, b: Self) -> u8 {
        imp::gt(self.0, b.0)
    }
    /// The lanes where self >= b (false where either is NaN).
    #[inline(always)]
    pub fn ge(self, b: Self) -> u8 {
        imp::ge(self.0, b.0)
    }
    /// 1/sqrt(self). With AVX-512: the 14-bit estimate of `vrsqrt14pd` and two Newton steps
    /// y <- y (3/2 - x y^2 / 2), which square the relative error each (2^-14 -> 2^-28 -> below
    /// 2^-52, then a few ulp of round-off), a fraction of the cost of a square root and a
    /// division (neither is fully pipelined). A PD bond force w (1/|xi| - 1/r) then carries a
    /// relative error of a few ulp / s, about 1e-12 at the smallest stretches that matter, far
    /// below the discretisation error.
    /// Elsewhere: the square root and a division.
    #[inline(always)]
    pub fn inv_sqrt(self) -> Self {
        F64x8(imp::inv_sqrt(self.0))
    }
}

impl Add for F64x8 {
    type Output = Self;
    #[inline(always)]
    fn add(self, b: Self) -> Self {
        F64x8(imp::add(self.0, b.0))
    }
}

impl Sub for F64x8 {
    type Output = Self;
    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        F64x8(imp::sub(self.0, b.0))
    }
}

impl Mul for F64x8 {
    type Output = Self;
    #[inline(always)]
    fn mul(self, b: Self) -> Self {
        F64x8(imp::mul(self.0, b.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lanes(f: impl Fn(usize) -> f64) -> F64x8 {
        let a: [f64; 8] = std::array::from_fn(f);
        unsafe { F64x8::load(a.as_ptr()) }
    }

    #[test]
    fn lane_operations_match_scalar_arithmetic() {
        let a = lanes(|l| 1.0 + l as f64 * 0.37);
        let b = lanes(|l| 2.5 - l as f64 * 0.61);
        let (x, y) = (a.to_array(), b.to_array());
        for l in 0..8 {
            assert_eq!((a + b).to_array()[l], x[l] + y[l]);
            assert_eq!((a - b).to_array()[l], x[l] - y[l]);
            assert_eq!((a * b).to_array()[l], x[l] * y[l]);
            let fma = a.mul_add(b, a).to_array()[l];
            assert!((fma - (x[l] * y[l] + x[l])).abs() <= 1e-15 * fma.abs().max(1.0));
        }
        let gt = a.gt(b);
        let ge = a.ge(a);
        assert_eq!(ge, 0xff);
        for l in 0..8 {
            assert_eq!(gt & (1 << l) != 0, x[l] > y[l], "lane {l}");
        }
        let nan = lanes(|l| if l == 3 { f64::NAN } else { 1.0 });
        assert_eq!(nan.ge(F64x8::zero()), !(1u8 << 3));
    }

    #[test]
    fn masks_select_lanes_and_masked_loads_read_nothing_else() {
        let data: Vec<f64> = (0..8).map(|l| 10.0 + l as f64).collect();
        for bits in [0u8, 1, 0x80, 0x5a, 0xa5, 0xff] {
            let v = unsafe { F64x8::maskz_load(bits, data.as_ptr()) }.to_array();
            let m = F64x8::splat(2.0)
                .maskz_mul(bits, F64x8::splat(3.0))
                .to_array();
            let picked = F64x8::splat(-1.0)
                .select(bits, F64x8::splat(f64::NAN))
                .to_array();
            for l in 0..8 {
                let on = bits & (1 << l) != 0;
                assert_eq!(v[l], if on { data[l] } else { 0.0 });
                assert_eq!(m[l], if on { 6.0 } else { 0.0 });
                assert_eq!(picked[l] == -1.0, on);
                assert_eq!(picked[l].is_nan(), !on);
            }
        }
    }

    #[test]
    fn inverse_square_root_is_accurate_to_a_few_ulp() {
        for scale in [1e-12, 1e-7, 1.0, 1e6] {
            let x = lanes(|l| scale * (0.5 + 0.77 * l as f64));
            let y = x.inv_sqrt().to_array();
            for (l, &v) in x.to_array().iter().enumerate() {
                let exact = 1.0 / v.sqrt();
                assert!(
                    (y[l] - exact).abs() <= 16.0 * f64::EPSILON * exact,
                    "{v}: {}",
                    y[l]
                );
            }
        }
    }
}
