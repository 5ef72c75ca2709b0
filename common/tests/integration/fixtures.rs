use ntm_common::scene::{MeshBuilder, Placement, TriangleMesh};

/// The cube `[-h, h]³` shifted by `(x, y, z)`, `cells` per edge.
pub fn cube(x: f32, y: f32, z: f32, h: f32, cells: usize) -> TriangleMesh {
    let mut b = MeshBuilder::default();
    b.lattice_box(Placement { x, y, base_z: z - h, yaw_rad: 0.0 }, [h, h, h], [cells; 3]);
    b.finish()
}

/// A thin wall: the box `[-0.005, 0.005] × [-0.5, 0.5] × [0, 0.5]`.
pub fn wall() -> TriangleMesh {
    let mut b = MeshBuilder::default();
    b.lattice_box(Placement { x: 0.0, y: 0.0, base_z: 0.0, yaw_rad: 0.0 }, [0.005, 0.5, 0.25], [1, 1, 1]);
    b.finish()
}

/// Writes a mesh as OBJ text (1-based faces), for import tests.
pub fn obj_text(mesh: &TriangleMesh) -> String {
    let mut s = String::new();
    for v in &mesh.vertices {
        s += &format!("v {} {} {}\n", v[0], v[1], v[2]);
    }
    for t in &mesh.triangles {
        s += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s
}
