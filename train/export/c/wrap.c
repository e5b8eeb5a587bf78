/* Angle wrapped to (-pi, pi] (baselines.pid.wrap_pi). */
static float qg_wrap_pi(float a)
{
    return a - QG_TWO_PI * floorf((a + QG_PI) / QG_TWO_PI);
}
