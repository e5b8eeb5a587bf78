// FLOP counting for docs/deploy.md (host only, not part of an export): compiled as C++, the
// export's `float` becomes QgCf, a float that counts every arithmetic operation it takes part in.
#include <cmath>
struct QgCount { static unsigned long add, mul, div, cmp, fn, sqrt; };
unsigned long QgCount::add, QgCount::mul, QgCount::div, QgCount::cmp, QgCount::fn, QgCount::sqrt;
struct QgCf {
    float v;
    QgCf() : v(0.0f) {}
    QgCf(double x) : v((float)x) {}
    explicit operator double() const { return v; }
    explicit operator int() const { return (int)v; }
    QgCf &operator+=(QgCf o) { QgCount::add++; v += o.v; return *this; }
    QgCf &operator-=(QgCf o) { QgCount::add++; v -= o.v; return *this; }
    QgCf &operator*=(QgCf o) { QgCount::mul++; v *= o.v; return *this; }
    QgCf &operator/=(QgCf o) { QgCount::div++; v /= o.v; return *this; }
    QgCf operator-() const { return QgCf(-v); }
};
inline QgCf operator+(QgCf a, QgCf b) { QgCount::add++; return QgCf(a.v + b.v); }
inline QgCf operator-(QgCf a, QgCf b) { QgCount::add++; return QgCf(a.v - b.v); }
inline QgCf operator*(QgCf a, QgCf b) { QgCount::mul++; return QgCf(a.v * b.v); }
inline QgCf operator/(QgCf a, QgCf b) { QgCount::div++; return QgCf(a.v / b.v); }
#define QG_CMP(op) inline bool operator op(QgCf a, QgCf b) { QgCount::cmp++; return a.v op b.v; }
QG_CMP(<) QG_CMP(>) QG_CMP(<=) QG_CMP(>=) QG_CMP(==) QG_CMP(!=)
#define QG_F1(name) inline QgCf name##_c(QgCf a) { QgCount::fn++; return QgCf(std::name(a.v)); }
QG_F1(sin) QG_F1(cos) QG_F1(asin) QG_F1(floor)
inline QgCf sqrt_c(QgCf a) { QgCount::sqrt++; return QgCf(std::sqrt(a.v)); }
 QG_F1(tanh) QG_F1(exp) QG_F1(expm1) QG_F1(fabs)
inline QgCf atan2_c(QgCf a, QgCf b) { QgCount::fn++; return QgCf(std::atan2(a.v, b.v)); }
inline QgCf fmin_c(QgCf a, QgCf b) { QgCount::cmp++; return a.v < b.v ? a : b; }
inline QgCf fmax_c(QgCf a, QgCf b) { QgCount::cmp++; return a.v > b.v ? a : b; }
#define sinf sin_c
#define cosf cos_c
#define asinf asin_c
#define sqrtf sqrt_c
#define floorf floor_c
#define tanhf tanh_c
#define expf exp_c
#define expm1f expm1_c
#define fabsf fabs_c
#define atan2f atan2_c
#define fminf fmin_c
#define fmaxf fmax_c
#define float QgCf
