//! The real-time paths do not allocate (counting global allocator over warm calls).
use ctr_alloc_count::allocations;
use ctr_model::*;

#[global_allocator]
static A: ctr_alloc_count::CountingAllocator = ctr_alloc_count::CountingAllocator;

#[test]
fn ivp_bvp_jacobian_and_following_do_not_allocate() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let q0 = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
    let eq0 = solve(&robot, &s, &q0, None).unwrap();
    let mut d = IvpDerivatives::default();
    let mut pts = Vec::with_capacity(1000);
    let w = Wrench::force(nalgebra::Vector3::new(0.01, 0.0, -0.02));
    let mut eq = eq0;
    let ((), n) = allocations(|| {
        for k in 0..100 {
            // 100 changing problems on the same (stack) workspace
            let mut q = q0;
            q[3] += 0.01 * k as f64;
            q[0] -= 1e-4 * k as f64;
            let sol = ivp(&robot, &s, &q, eq.psi()).unwrap();
            std::hint::black_box(sol);
            let mut e = [0.0; 3];
            let mut m = nalgebra::SMatrix::<f64, MAX_TUBES, MAX_TUBES>::zeros();
            residual_psi_jacobian(&robot, &s, &q, eq.psi(), &mut e, &mut m).unwrap();
            std::hint::black_box((e, m));
            ivp_derivatives(&robot, &s, &q, eq.psi(), &mut d).unwrap();
            eq = follow(&robot, &s, &eq, &q, None).unwrap();
            let warm = solve_from(&robot, &s, &q, eq.psi(), None).unwrap();
            std::hint::black_box(tip_jacobian(&robot, &s, &warm).unwrap());
            std::hint::black_box(pose_jacobian(&robot, &s, &warm, Frame::Body).unwrap());
            if k % 20 == 0 {
                std::hint::black_box(solve(&robot, &s, &q, None).unwrap());
                std::hint::black_box(compliance(&robot, &s, &warm).unwrap());
                std::hint::black_box(pose_compliance(&robot, &s, &warm, Frame::Spatial).unwrap());
                let loaded = solve(&robot, &s, &q, Some(&w)).unwrap();
                std::hint::black_box(pose_jacobian(&robot, &s, &loaded, Frame::Spatial).unwrap());
                std::hint::black_box(pose_compliance(&robot, &s, &loaded, Frame::Body).unwrap());
                backbone(&robot, &s, &q, eq.psi(), 0.001, &mut pts).unwrap();
            }
        }
    });
    assert_eq!(n, 0, "allocations in warm model calls");
}
