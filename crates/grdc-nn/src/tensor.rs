//! Dense `f32` tensors: row-major, contiguous, with a small inline shape.

use std::fmt;

/// The largest rank a [`Shape`] can hold.
pub const MAX_RANK: usize = 6;

/// A tensor shape of rank 0..=[`MAX_RANK`], stored inline (no allocation).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    dims: [usize; MAX_RANK],
    rank: u8,
}

impl Shape {
    /// A shape from its dimensions; panics if the rank exceeds [`MAX_RANK`].
    pub fn new(dims: &[usize]) -> Self {
        assert!(dims.len() <= MAX_RANK, "rank {} exceeds the maximum {MAX_RANK}", dims.len());
        let mut d = [1usize; MAX_RANK];
        d[..dims.len()].copy_from_slice(dims);
        Self { dims: d, rank: dims.len() as u8 }
    }

    /// The rank-0 shape of a scalar.
    pub fn scalar() -> Self {
        Self::new(&[])
    }

    /// The dimensions.
    pub fn dims(&self) -> &[usize] {
        &self.dims[..self.rank as usize]
    }

    /// Number of dimensions.
    pub fn rank(&self) -> usize {
        self.rank as usize
    }

    /// Number of elements (1 for a scalar).
    pub fn numel(&self) -> usize {
        self.dims().iter().product()
    }

    /// Size of the last axis (1 for a scalar).
    pub fn last(&self) -> usize {
        self.dims().last().copied().unwrap_or(1)
    }

    /// Product of all axes but the last: the number of "rows" of a row-wise op.
    pub fn rows(&self) -> usize {
        let d = self.dims();
        if d.is_empty() { 1 } else { d[..d.len() - 1].iter().product() }
    }

    /// Size of axis `axis`; panics if out of range.
    pub fn dim(&self, axis: usize) -> usize {
        assert!(axis < self.rank(), "axis {axis} out of range for shape {self:?}");
        self.dims[axis]
    }

    /// The shape with axis `axis` replaced by `size`.
    pub fn with_dim(&self, axis: usize, size: usize) -> Self {
        let mut s = *self;
        assert!(axis < s.rank(), "axis {axis} out of range for shape {self:?}");
        s.dims[axis] = size;
        s
    }

    /// The shape with axis `axis` removed (in place of the inline dimensions: no allocation,
    /// so reductions along an axis stay allocation-free in a rollout step).
    pub fn without(&self, axis: usize) -> Self {
        let r = self.rank();
        assert!(axis < r, "axis {axis} out of range for shape {self:?}");
        let mut s = *self;
        s.dims.copy_within(axis + 1..r, axis);
        s.dims[r - 1] = 1;
        s.rank -= 1;
        s
    }

    /// `(outer, size, inner)` around `axis`: the products of the axes before and after it.
    pub fn split_at_axis(&self, axis: usize) -> (usize, usize, usize) {
        let d = self.dims();
        assert!(axis < d.len(), "axis {axis} out of range for shape {self:?}");
        (d[..axis].iter().product(), d[axis], d[axis + 1..].iter().product())
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.dims())
    }
}

impl From<&[usize]> for Shape {
    fn from(d: &[usize]) -> Self {
        Shape::new(d)
    }
}

impl<const N: usize> From<[usize; N]> for Shape {
    fn from(d: [usize; N]) -> Self {
        Shape::new(&d)
    }
}

/// A dense, row-major, contiguous `f32` tensor.
#[derive(Clone, PartialEq)]
pub struct Tensor {
    shape: Shape,
    data: Vec<f32>,
}

impl Tensor {
    /// A tensor from a shape and its row-major data; panics if the lengths differ.
    pub fn from_vec(shape: impl Into<Shape>, data: Vec<f32>) -> Self {
        let shape = shape.into();
        assert_eq!(
            shape.numel(),
            data.len(),
            "Tensor::from_vec: shape {shape:?} needs {} elements, got {}",
            shape.numel(),
            data.len()
        );
        Self { shape, data }
    }

    /// A tensor copied from a slice.
    pub fn from_slice(shape: impl Into<Shape>, data: &[f32]) -> Self {
        Self::from_vec(shape, data.to_vec())
    }

    /// All zeros.
    pub fn zeros(shape: impl Into<Shape>) -> Self {
        let shape = shape.into();
        Self { shape, data: vec![0.0; shape.numel()] }
    }

    /// Every element equal to `value`.
    pub fn full(shape: impl Into<Shape>, value: f32) -> Self {
        let shape = shape.into();
        Self { shape, data: vec![value; shape.numel()] }
    }

    /// A rank-0 tensor holding `value`.
    pub fn scalar(value: f32) -> Self {
        Self { shape: Shape::scalar(), data: vec![value] }
    }

    /// The shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// The dimensions.
    pub fn dims(&self) -> &[usize] {
        self.shape.dims()
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// The row-major data.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The row-major data, mutable.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// The data vector, consuming the tensor.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// The only element of a one-element tensor; panics otherwise.
    pub fn item(&self) -> f32 {
        assert_eq!(self.data.len(), 1, "item() on a tensor of shape {:?}", self.shape);
        self.data[0]
    }

    /// The same data under another shape with the same number of elements.
    pub fn reshape(mut self, shape: impl Into<Shape>) -> Self {
        let shape = shape.into();
        assert_eq!(
            shape.numel(),
            self.data.len(),
            "reshape: cannot view {:?} as {shape:?}",
            self.shape
        );
        self.shape = shape;
        self
    }

    /// Row `r` of a tensor seen as `[rows, last]`.
    pub fn row(&self, r: usize) -> &[f32] {
        let c = self.shape.last();
        &self.data[r * c..(r + 1) * c]
    }

    /// Largest absolute element-wise difference to `other` (shapes must match).
    pub fn max_abs_diff(&self, other: &Tensor) -> f32 {
        assert_eq!(self.shape, other.shape, "max_abs_diff: shapes differ");
        self.data.iter().zip(&other.data).fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
    }

    pub(crate) fn from_parts(shape: Shape, data: Vec<f32>) -> Self {
        debug_assert_eq!(shape.numel(), data.len());
        Self { shape, data }
    }
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.data.len().min(8);
        write!(f, "Tensor{:?}{:?}", self.shape, &self.data[..n])?;
        if self.data.len() > n {
            write!(f, "…")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_helpers() {
        let s = Shape::new(&[2, 3, 4]);
        assert_eq!(s.numel(), 24);
        assert_eq!(s.rows(), 6);
        assert_eq!(s.last(), 4);
        assert_eq!(s.split_at_axis(1), (2, 3, 4));
        assert_eq!(s.without(1).dims(), &[2, 4]);
        assert_eq!(s.without(1), Shape::new(&[2, 4]), "equal to the shape built directly");
        assert_eq!(s.without(2), Shape::new(&[2, 3]));
        assert_eq!(Shape::new(&[5]).without(0), Shape::scalar());
        assert_eq!(Shape::scalar().numel(), 1);
    }

    #[test]
    #[should_panic(expected = "needs 6 elements, got 5")]
    fn from_vec_checks_length() {
        let _ = Tensor::from_vec([2, 3], vec![0.0; 5]);
    }
}
