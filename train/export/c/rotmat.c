/* R = Rz(psi) Ry(theta) Rx(phi), row-major, body to world (baselines.pid.euler_to_rotmat). */
static void qg_euler_to_rotmat(float phi, float theta, float psi, float R[9])
{
    float cf = cosf(phi), sf = sinf(phi);
    float ct = cosf(theta), st = sinf(theta);
    float cp = cosf(psi), sp = sinf(psi);
    R[0] = cp * ct;
    R[1] = cp * st * sf - sp * cf;
    R[2] = cp * st * cf + sp * sf;
    R[3] = sp * ct;
    R[4] = sp * st * sf + cp * cf;
    R[5] = sp * st * cf - cp * sf;
    R[6] = -st;
    R[7] = ct * sf;
    R[8] = ct * cf;
}
