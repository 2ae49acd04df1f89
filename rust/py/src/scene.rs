//! `Scene`: obstacles, the ground plane and the vehicle's clearance to them.

use nalgebra::Vector3;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use quadnmpc_plant::scene::{ForestSpec, GateSpec, Obstacle, Scene, SceneData};

use crate::convert::{array_nd, shape_err, ArrayIn};
use crate::errors::{IntoPyResult, Kind};
use crate::reference::PyReference;

/// Obstacles (spheres, vertical cylinders, axis-aligned boxes), an optional ground plane and the
/// vehicle's radius; build one from obstacle mappings or with a generator.
///
/// An obstacle is a mapping with a ``kind``: ``{"kind": "sphere", "center": (x, y, z),
/// "radius": r}``, ``{"kind": "cylinder", "center": (x, y), "radius": r, "height": (z_min,
/// z_max) or None}`` (a vertical pillar; None: unbounded) or ``{"kind": "box", "min": (x, y,
/// z), "max": (x, y, z), "rounding": 0.0}`` [m]. The vehicle is a sphere of ``vehicle_radius``
/// around its centre of mass; its **clearance** to a surface is the signed distance minus that
/// radius (negative: collision).
///
/// Scenes are immutable, compare by value, and pickle (the copy is equal to the original).
///
/// Arguments:
///     obstacles: a sequence of obstacle mappings.
///     ground: height of the ground plane [m] (None: no ground).
///     vehicle_radius: the vehicle's radius [m] (default 0.3: the seed's 0.25 m arm plus
///         0.05 m of rotor tip).
///
/// Raises:
///     InvalidParameterError: an unknown kind or key, a non-positive radius or side, a box
///         rounding out of range (the message names the field, e.g. ``obstacles[2].radius``).
///     NonFiniteError: a NaN or infinite field.
#[pyclass(name = "Scene", module = "quadnmpc._core", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyScene {
    pub(crate) inner: Scene,
}

/// A `Scene` where a scene goes (a [`crate::json::Special`]: an env's
/// `obstacles.scene = {"fixed": {"scene": …}}`).
pub fn as_scene<'py>(_key: &str, v: &Bound<'py, PyAny>) -> Option<PyResult<Bound<'py, PyAny>>> {
    let s = v.cast::<PyScene>().ok()?;
    Some(crate::json::special_value(v.py(), &s.get().inner))
}

impl PyScene {
    /// Wrap a core scene.
    pub fn from_inner(inner: Scene) -> Self {
        Self { inner }
    }
}

/// The obstacle mappings of the Python API (`{"kind": "sphere", "center": …}`) in the Rust
/// crates' serde form (`{"sphere": {"center": …}}`); a mapping without `kind` is passed on as
/// it is (it may already be in that form).
fn tagged_to_serde<'py>(obstacles: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = obstacles.py();
    if obstacles.cast::<pyo3::types::PyString>().is_ok() {
        return Ok(obstacles.clone()); // refused, with its type, by the conversion
    }
    let Ok(iter) = obstacles.try_iter() else {
        return Ok(obstacles.clone());
    };
    let out = pyo3::types::PyList::empty(py);
    for item in iter {
        let item = item?;
        let converted = match item.cast::<pyo3::types::PyMapping>() {
            Ok(m) if m.contains("kind")? => {
                let rest = PyDict::new(py);
                let mut kind = None;
                for pair in m.items()?.iter() {
                    let (k, v): (Bound<'py, PyAny>, Bound<'py, PyAny>) = pair.extract()?;
                    if k.extract::<&str>().ok() == Some("kind") {
                        kind = Some(v);
                    } else {
                        rest.set_item(k, v)?;
                    }
                }
                let outer = PyDict::new(py);
                outer.set_item(kind.expect("checked above"), rest)?;
                outer.into_any()
            }
            _ => item,
        };
        out.append(converted)?;
    }
    Ok(out.into_any())
}

/// The serde form of obstacles (`[{"sphere": {…}}, …]`, from [`crate::json::serialize`]) as
/// the Python API shows them (`[{"kind": "sphere", …}, …]`).
fn serde_to_tagged<'py>(obstacles: Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = obstacles.py();
    let out = pyo3::types::PyList::empty(py);
    for item in obstacles.try_iter()? {
        let item = item?;
        let outer = item.cast::<PyDict>()?;
        let (kind, fields) = outer
            .iter()
            .next()
            .ok_or_else(|| Kind::Base.err("internal error: an empty obstacle"))?;
        let d = PyDict::new(py);
        d.set_item("kind", kind)?;
        d.update(fields.cast::<pyo3::types::PyMapping>()?)?;
        out.append(d)?;
    }
    Ok(out.into_any())
}

/// Positions `(3,)` → one point, `(n, 3)` → n points; the flag tells which.
fn points(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<(Vec<Vector3<f64>>, bool)> {
    let a = ArrayIn::new(obj, name)?;
    let single = match a.shape() {
        [3] => true,
        [_, 3] => false,
        other => return Err(shape_err(name, "(3,) or (n, 3)", other)),
    };
    let v = a.finite_values()?;
    let p = v
        .chunks_exact(3)
        .map(|c| Vector3::new(c[0], c[1], c[2]))
        .collect();
    Ok((p, single))
}

#[pymethods]
impl PyScene {
    // Documented in the class docs (the stub's `Scene` docstring).
    #[new]
    #[pyo3(
        signature = (obstacles = None, ground = None, vehicle_radius = quadnmpc_plant::scene::DEFAULT_VEHICLE_RADIUS),
        text_signature = "(obstacles=None, ground=None, vehicle_radius=0.3)"
    )]
    fn new(
        obstacles: Option<&Bound<'_, PyAny>>,
        ground: Option<f64>,
        vehicle_radius: f64,
    ) -> PyResult<Self> {
        let converted = obstacles.map(tagged_to_serde).transpose()?;
        let obstacles: Vec<Obstacle> = crate::json::from_mapping(converted.as_ref(), "obstacle")?;
        Ok(Self {
            inner: Scene::new(obstacles, ground, vehicle_radius).py()?,
        })
    }

    /// A scene from its mapping form (:meth:`to_dict`): ``obstacles``, ``ground`` and
    /// ``vehicle_radius``, each optional.
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown key or an invalid field.
    ///     NonFiniteError: a NaN or infinite field.
    #[staticmethod]
    fn from_dict(mapping: &Bound<'_, PyAny>) -> PyResult<Self> {
        let py = mapping.py();
        let m = mapping.cast::<pyo3::types::PyMapping>().map_err(|_| {
            Kind::InvalidParameter.err("Scene.from_dict takes a mapping (see Scene.to_dict)")
        })?;
        let copy = PyDict::new(py);
        for pair in m.items()?.iter() {
            let (k, v): (Bound<'_, PyAny>, Bound<'_, PyAny>) = pair.extract()?;
            let v = if k.extract::<&str>().ok() == Some("obstacles") {
                tagged_to_serde(&v)?
            } else {
                v
            };
            copy.set_item(k, v)?;
        }
        let data: SceneData = crate::json::from_mapping(Some(copy.as_any()), "scene")?;
        Ok(Self {
            inner: Scene::try_from(data).py()?,
        })
    }

    /// A pillar forest across the path of ``reference``: unbounded vertical cylinders at random
    /// times of its ``span``, offset across the path by up to ``band``, at least ``gap`` apart
    /// and ``keep_out`` from the start and end positions. Same seed, same forest.
    ///
    /// Arguments:
    ///     reference: the task whose path the forest crosses.
    ///     seed: the generator's seed.
    ///     **spec: ``count`` (20), ``span`` ((2, 20) s), ``band`` (1.5 m), ``radius`` ((0.15,
    ///         0.35) m), ``gap`` (1.0 m), ``keep_out`` (1.0 m), ``ground`` (0.0 m; None: no
    ///         ground), ``vehicle_radius`` (0.3 m).
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown or invalid setting.
    ///     NonFiniteError: a NaN or infinite setting.
    #[staticmethod]
    #[pyo3(signature = (reference, seed, **spec))]
    fn forest(
        reference: &PyReference,
        seed: u64,
        spec: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let spec = crate::json::with_overrides(
            &ForestSpec::default(),
            spec,
            "forest setting",
            Kind::NonFinite,
        )?;
        Ok(Self {
            inner: Scene::forest(&reference.inner, &spec, seed).py()?,
        })
    }

    /// Unbounded pillars of ``radius`` [m] standing on the path of ``reference`` at ``times``
    /// [s]: the reference passes through them.
    ///
    /// Raises:
    ///     InvalidParameterError: a non-positive radius.
    ///     NonFiniteError: a NaN or infinite time or size.
    #[staticmethod]
    #[pyo3(
        signature = (reference, times, radius = 0.1, ground = Some(0.0), vehicle_radius = quadnmpc_plant::scene::DEFAULT_VEHICLE_RADIUS),
        text_signature = "(reference, times, radius=0.1, ground=0.0, vehicle_radius=0.3)"
    )]
    fn pillars_on(
        reference: &PyReference,
        times: Vec<f64>,
        radius: f64,
        ground: Option<f64>,
        vehicle_radius: f64,
    ) -> PyResult<Self> {
        Ok(Self {
            inner: Scene::pillars_on(&reference.inner, &times, radius, ground, vehicle_radius)
                .py()?,
        })
    }

    /// ``count`` pillars of ``radius`` on the path of ``reference`` at random times of ``span``
    /// [s] (default (0.5, 6.0)), at least ``gap`` apart and ``keep_out`` from the start position
    /// [m] (fewer if they do not fit). Same seed, same pillars.
    ///
    /// Raises:
    ///     InvalidParameterError: an invalid setting.
    ///     NonFiniteError: a NaN or infinite setting.
    #[staticmethod]
    #[pyo3(
        signature = (reference, seed, count = 2, span = None, radius = 0.1, gap = 0.5, keep_out = 0.5, ground = Some(0.0), vehicle_radius = quadnmpc_plant::scene::DEFAULT_VEHICLE_RADIUS),
        text_signature = "(reference, seed, count=2, span=None, radius=0.1, gap=0.5, keep_out=0.5, ground=0.0, vehicle_radius=0.3)"
    )]
    #[allow(clippy::too_many_arguments)]
    fn random_pillars_on(
        reference: &PyReference,
        seed: u64,
        count: usize,
        span: Option<&Bound<'_, PyAny>>,
        radius: f64,
        gap: f64,
        keep_out: f64,
        ground: Option<f64>,
        vehicle_radius: f64,
    ) -> PyResult<Self> {
        let span = match span {
            Some(s) if !s.is_none() => crate::convert::vector::<2>(s, "span")?,
            _ => [0.5, 6.0],
        };
        Ok(Self {
            inner: Scene::random_pillars_on(
                &reference.inner,
                count,
                span,
                radius,
                gap,
                keep_out,
                ground,
                vehicle_radius,
                seed,
            )
            .py()?,
        })
    }

    /// A gate at each of ``times`` [s] on the path of ``reference``: a frame of four boxes
    /// centred on the reference, facing the horizontal axis nearest its direction of travel.
    ///
    /// Arguments:
    ///     reference: the task the gates stand on.
    ///     times: when the reference passes each gate [s].
    ///     **spec: ``width`` (1.0 m), ``height`` (1.0 m) of the opening, ``frame`` (0.1 m) bar
    ///         thickness, ``depth`` (0.1 m), ``ground`` (0.0 m; the posts stand on it; None: no
    ///         ground), ``vehicle_radius`` (0.3 m).
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown or invalid setting.
    ///     NonFiniteError: a NaN or infinite setting or time.
    #[staticmethod]
    #[pyo3(signature = (reference, times, **spec))]
    fn gates(
        reference: &PyReference,
        times: Vec<f64>,
        spec: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let spec = crate::json::with_overrides(
            &GateSpec::default(),
            spec,
            "gate setting",
            Kind::NonFinite,
        )?;
        Ok(Self {
            inner: Scene::gates(&reference.inner, &times, &spec).py()?,
        })
    }

    /// The obstacles, as mappings (the constructor's form).
    #[getter]
    fn obstacles<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        serde_to_tagged(crate::json::serialize(py, &self.inner.obstacles())?)
    }

    /// Height of the ground plane [m], or None.
    #[getter]
    fn ground(&self) -> Option<f64> {
        self.inner.ground()
    }

    /// Vehicle radius [m].
    #[getter]
    fn vehicle_radius(&self) -> f64 {
        self.inner.vehicle_radius()
    }

    /// The scene as a mapping (``obstacles``, ``ground``, ``vehicle_radius``) that
    /// :meth:`from_dict` reads back, e.g. for an env config or JSON.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let d = PyDict::new(py);
        d.set_item("obstacles", self.obstacles(py)?)?;
        d.set_item("ground", self.inner.ground())?;
        d.set_item("vehicle_radius", self.inner.vehicle_radius())?;
        Ok(d.into_any())
    }

    /// This scene with ``other``'s obstacles added (``other``'s ground if this one has none;
    /// this scene's vehicle radius).
    fn merged(&self, other: &PyScene) -> Self {
        Self {
            inner: self.inner.merged(&other.inner),
        }
    }

    /// Vehicle clearance [m] at ``position`` ``(3,)`` (a float) or ``(n, 3)`` (``(n,)``): the
    /// signed distance to the nearest surface minus the vehicle radius (+inf for an empty
    /// scene).
    ///
    /// Raises:
    ///     ShapeError: not ``(3,)`` or ``(n, 3)``.
    ///     NonFiniteError: NaN or infinity.
    fn clearance<'py>(
        &self,
        py: Python<'py>,
        position: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (p, single) = points(position, "position")?;
        let c: Vec<f64> = p.iter().map(|p| self.inner.clearance(p)).collect();
        if single {
            Ok(c[0].into_pyobject(py)?.into_any())
        } else {
            array_nd(py, &[c.len()], c)
        }
    }

    /// Gradient of :meth:`clearance` with respect to the position: a unit vector ``(3,)`` or
    /// ``(n, 3)`` (zeros for an empty scene).
    ///
    /// Raises:
    ///     ShapeError: not ``(3,)`` or ``(n, 3)``.
    ///     NonFiniteError: NaN or infinity.
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        position: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (p, single) = points(position, "position")?;
        let g: Vec<f64> = p
            .iter()
            .flat_map(|p| {
                let g = self
                    .inner
                    .nearest(p)
                    .map_or(Vector3::zeros(), |s| s.gradient);
                [g.x, g.y, g.z]
            })
            .collect();
        if single {
            array_nd(py, &[3], g)
        } else {
            array_nd(py, &[p.len(), 3], g)
        }
    }

    /// The at most ``k`` surfaces nearest to ``position`` ``(3,)`` with clearance below
    /// ``reach`` [m], nearest first: a tuple ``(index, clearance, gradient)`` of arrays
    /// ``(m,)`` int64, ``(m,)`` and ``(m, 3)``. Index ``len(scene)`` is the ground plane.
    ///
    /// Raises:
    ///     ShapeError: ``position`` is not ``(3,)``.
    ///     NonFiniteError: NaN or infinity in ``position``.
    ///     InvalidParameterError: ``reach`` is NaN.
    #[pyo3(signature = (position, k = 8, reach = f64::INFINITY))]
    fn nearest<'py>(
        &self,
        py: Python<'py>,
        position: &Bound<'py, PyAny>,
        k: usize,
        reach: f64,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let p = crate::convert::vector::<3>(position, "position")?;
        if reach.is_nan() {
            return Err(Kind::InvalidParameter.err("`reach` must not be NaN"));
        }
        let mut near = Vec::new();
        self.inner.near(&Vector3::from(p), k, reach, &mut near);
        let index: Vec<i64> = near.iter().map(|s| s.index as i64).collect();
        let clearance: Vec<f64> = near.iter().map(|s| s.clearance).collect();
        let gradient: Vec<f64> = near
            .iter()
            .flat_map(|s| [s.gradient.x, s.gradient.y, s.gradient.z])
            .collect();
        let m = near.len();
        PyTuple::new(
            py,
            [
                numpy::PyArray1::from_vec(py, index).into_any(),
                array_nd(py, &[m], clearance)?,
                array_nd(py, &[m, 3], gradient)?,
            ],
        )
    }

    /// Safety metrics of a flight's positions ``(n, 3)`` (or one ``(3,)``) [m]: ``samples``,
    /// ``collision_samples`` (clearance < 0), ``collided``, ``violation_samples`` (clearance <
    /// ``margin``), ``max_violation_depth_m`` (``max(0, margin - clearance)``) and
    /// ``min_clearance_m`` (+inf for an empty scene).
    ///
    /// Raises:
    ///     ShapeError: not ``(3,)`` or ``(n, 3)``.
    ///     NonFiniteError: NaN or infinity in ``positions``.
    ///     InvalidParameterError: ``margin`` negative or not finite.
    #[pyo3(signature = (positions, margin = 0.0))]
    fn safety<'py>(
        &self,
        py: Python<'py>,
        positions: &Bound<'py, PyAny>,
        margin: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (p, _) = points(positions, "positions")?;
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(Kind::InvalidParameter
                .err(format!("`margin` must be finite and >= 0, got {margin}")));
        }
        let m = self.inner.safety(&p, margin);
        let d = PyDict::new(py);
        d.set_item("samples", m.samples)?;
        d.set_item("collision_samples", m.collision_samples)?;
        d.set_item("collided", m.collided)?;
        d.set_item("violation_samples", m.violation_samples)?;
        d.set_item("max_violation_depth_m", m.max_violation_depth_m)?;
        d.set_item("min_clearance_m", m.min_clearance_m)?;
        Ok(d.into_any())
    }

    /// Raise ``InvalidParameterError`` if ``position`` ``(3,)`` is inside an obstacle
    /// (negative clearance).
    fn check_free(&self, position: &Bound<'_, PyAny>) -> PyResult<()> {
        let p = crate::convert::vector::<3>(position, "position")?;
        self.inner.check_free(&Vector3::from(p), "position").py()
    }

    /// Number of obstacles (the ground plane not counted).
    fn __len__(&self) -> usize {
        self.inner.obstacles().len()
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let cls = py.get_type::<Self>();
        let dict = slf.get().to_dict(py)?;
        Ok((cls.getattr("from_dict")?, PyTuple::new(py, [dict])?))
    }

    fn __repr__(&self) -> String {
        self.inner.to_string()
    }
}
