//! The Box2D scene of the cell: the world, the surface with its hole, the wrist, the
//! gripper with the peg, and the springs between wrist and gripper, built from a
//! [`SimConfig`]. It changes with the cell's geometry and physics set-up; [`super`] runs
//! episodes on it.

use boxdd::{
    BodyId, BodyType, Foundation, JointId, Polygon, ShapeDef, SurfaceMaterial, Vec2, World, shapes,
};
use transam_env::EnvError;

use super::{Pose, box2d, pose_from};
use crate::config::{SPRING_COUNT, SimConfig};

/// One Box2D world of the cell. Rebuilt at every reset so that an episode depends only on
/// the seed (no warm-start caches carried over).
pub(super) struct Scene {
    pub(super) world: World,
    pub(super) wrist: BodyId,
    pub(super) gripper: BodyId,
    pub(super) joints: [JointId; SPRING_COUNT],
}

/// The hole's static blocks in the hole frame (convex polygons): left, right, bottom.
pub fn surface_polygons_local(config: &SimConfig) -> Vec<Vec<[f32; 2]>> {
    let hg = config.peg_half_width + 0.5 * config.hole_clearance;
    let l = config.surface_block_length;
    let t = config.surface_thickness;
    let c = config.hole_chamfer;
    let d = config.hole_depth;
    let mut left = vec![[-hg - l, -t], [-hg, -t], [-hg, -c]];
    if c > 0.0 {
        left.push([-hg - c, 0.0]);
    }
    left.push([-hg - l, 0.0]);
    let right: Vec<[f32; 2]> = left.iter().rev().map(|p| [-p[0], p[1]]).collect();
    let bottom = vec![[-hg, -t], [hg, -t], [hg, -d], [-hg, -d]];
    vec![left, right, bottom]
}

impl Scene {
    pub(super) fn build(
        config: &SimConfig,
        phi: f32,
        wrist_pos: [f32; 2],
        wrist_angle: f32,
    ) -> Result<Scene, EnvError> {
        use BodyType::{Dynamic, Kinematic, Static};
        let foundation = Foundation::initialize_default().map_err(box2d("initialize"))?;
        let def = foundation
            .world_builder()
            .gravity(Vec2::new(0.0, -config.gravity))
            // The gripper hangs off a kinematic body, which is outside Box2D's islands:
            // a sleeping gripper would not follow the wrist.
            .enable_sleep(false)
            .build()
            .map_err(box2d("world definition"))?;
        let mut world = foundation
            .create_world(def)
            .map_err(box2d("create world"))?;

        let material = SurfaceMaterial::new()
            .with_friction(config.friction)
            .and_then(|m| m.with_restitution(config.restitution))
            .map_err(box2d("material"))?;

        let surface = add_body(&mut world, Static, [0.0; 2], phi, "surface body")?;
        let static_shape = ShapeDef::builder()
            .material(material)
            .build()
            .map_err(box2d("surface shape"))?;
        for poly in surface_polygons_local(config) {
            let polygon =
                shapes::polygon_from_points(poly, 0.0).map_err(box2d("surface polygon"))?;
            add_polygon(
                &mut world,
                surface,
                &static_shape,
                &polygon,
                "surface polygon",
            )?;
        }

        let wrist = add_body(&mut world, Kinematic, wrist_pos, wrist_angle, "wrist body")?;
        let wrist_shape = ShapeDef::builder()
            .material(material)
            .build()
            .map_err(box2d("wrist shape"))?;
        let wrist_box = shapes::box_polygon(config.wrist_half_width, config.wrist_half_height)
            .map_err(box2d("wrist box"))?;
        add_polygon(&mut world, wrist, &wrist_shape, &wrist_box, "wrist box")?;

        let wrist_pose = pose_from(wrist_pos, wrist_angle);
        let gripper_pos = wrist_pose.apply([0.0, -config.wrist_to_gripper()]);
        let gripper = add_body(
            &mut world,
            Dynamic,
            gripper_pos,
            wrist_angle,
            "gripper body",
        )?;
        let (ghw, ghh) = (config.gripper_half_width, config.gripper_half_height);
        let gripper_density = config.gripper_mass / (4.0 * ghw * ghh);
        let gripper_shape = solid_shape(material, gripper_density, "gripper shape")?;
        let gripper_box = shapes::box_polygon(ghw, ghh).map_err(box2d("gripper box"))?;
        let (phw, pl) = (config.peg_half_width, config.peg_length);
        let peg_density = config.peg_mass / (2.0 * phw * pl);
        let peg_shape = solid_shape(material, peg_density, "peg shape")?;
        let peg_box = shapes::polygon_from_points(
            [
                [-phw, -ghh],
                [phw, -ghh],
                [phw, -ghh - pl],
                [-phw, -ghh - pl],
            ],
            0.0,
        )
        .map_err(box2d("peg box"))?;
        add_polygon(
            &mut world,
            gripper,
            &gripper_shape,
            &gripper_box,
            "gripper box",
        )?;
        add_polygon(&mut world, gripper, &peg_shape, &peg_box, "peg box")?;

        let gripper_pose = pose_from(gripper_pos, wrist_angle);
        let mut joints = Vec::with_capacity(SPRING_COUNT);
        for spring in &config.springs {
            let a = wrist_pose.apply(spring.wrist_anchor);
            let b = gripper_pose.apply(spring.gripper_anchor);
            let id = world
                .distance(wrist, gripper)
                .anchors_world(a, b)
                .length(spring.rest_length)
                .spring(spring.hertz, spring.damping_ratio)
                .build()
                .map_err(box2d("spring joint"))?;
            joints.push(id);
        }
        let joints: [JointId; SPRING_COUNT] = joints
            .try_into()
            .map_err(|_| EnvError::invalid("springs", "expected eight springs"))?;
        Ok(Scene {
            world,
            wrist,
            gripper,
            joints,
        })
    }

    pub(super) fn pose(&mut self, body: BodyId) -> Result<Pose, EnvError> {
        let b = self.world.body(body).map_err(box2d("read body"))?;
        let p = b.position().map_err(box2d("read body"))?;
        let r = b.rotation().map_err(box2d("read body"))?;
        Ok(Pose {
            p: [p.x, p.y],
            c: r.cosine(),
            s: r.sine(),
        })
    }
}

/// A new body of `body_type` at `position` and `angle`; `what` names it in errors.
fn add_body(
    world: &mut World,
    body_type: BodyType,
    position: [f32; 2],
    angle: f32,
    what: &'static str,
) -> Result<BodyId, EnvError> {
    let def = world
        .body_builder()
        .body_type(body_type)
        .position(position)
        .angle(angle)
        .build()
        .map_err(box2d(what))?;
    world.create_body(def).map_err(box2d(what))
}

/// A shape definition of `material` at `density`; `what` names it in errors.
fn solid_shape(
    material: SurfaceMaterial,
    density: f32,
    what: &'static str,
) -> Result<ShapeDef, EnvError> {
    ShapeDef::builder()
        .material(material)
        .density(density)
        .build()
        .map_err(box2d(what))
}

/// Attaches `polygon` with `shape` to `body`; `what` names it in errors.
fn add_polygon(
    world: &mut World,
    body: BodyId,
    shape: &ShapeDef,
    polygon: &Polygon,
    what: &'static str,
) -> Result<(), EnvError> {
    world
        .body(body)
        .and_then(|mut b| b.create_polygon(shape, polygon))
        .map(drop)
        .map_err(box2d(what))
}
