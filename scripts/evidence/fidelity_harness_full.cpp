// The reference harness (../shared/reference/ode-harness/harness.cpp) with a per-body TRACE (issue 27):
// every body's position, quaternion, linear and angular velocity per step, and with MASSDUMP=1 every
// body's start position, mass and rotation. Our code around the ORIGINAL program source, which it
// #includes unmodified (never copied here). Built and run by scripts/evidence/fidelity_trace_data.sh.
// Headless genome-evaluation harness around the ORIGINAL program source (unmodified, #included).
// Build: g++ -O0 -DPROG='"main_sqbase.cpp"' harness.cpp -lode ...
// Usage: harness GENOMES OUT [TRACE_INDEX TRACE_STEPS TRACE_OUT]
#define main orig_main
#include PROG
#undef main
#include <cstdio>
#include <sstream>
#include <cstdlib>
extern "C" {
void dsSimulationLoop(int, char **, int, int, dsFunctions *) {}
void dsSetViewpoint(float *, float *) {}
double dsElapsedTime() { return 0; }
void dsSetColor(float, float, float) {}
void dsSetColorAlpha(float, float, float, float) {}
void dsSetTexture(int) {}
void dsDrawBox(const float *, const float *, const float *) {}
void dsDrawSphere(const float *, const float *, float) {}
void dsDrawCapsule(const float *, const float *, float, float) {}
void dsDrawCylinder(const float *, const float *, float, float) {}
void dsDrawLine(const float *, const float *) {}
}
int main(int argc, char **argv) {
    dInitODE2(0);
    std::ifstream in(argv[1]);
    FILE *out = fopen(argv[2], "w");
    std::string ex = std::string(argv[2]) + ".extra"; FILE *extra = fopen(ex.c_str(), "w");
    int trace_k = argc > 3 ? atoi(argv[3]) : -1;
    int trace_n = argc > 4 ? atoi(argv[4]) : 0;
    FILE *tr = argc > 5 ? fopen(argv[5], "w") : NULL;
    std::string line;
    int k = 0;
    while (std::getline(in, line)) {
        if (line.empty()) continue;
        std::istringstream ss(line);
        std::vector<double> g;
        double v;
        while (ss >> v) g.push_back(v);
        Walker *w = new Walker(k, g);
        w->iswinner = true;  // the program's final-winner path: finalset() instead of kill(), world kept
        w->init();
        const int nb = w->exbody[0] ? 11 : 9;  // the default body (fidelity_def_program.sh) has no sphere or base
        if (getenv("MASSDUMP")) {  // MASSDUMP: every body's mass, centre and inertia, and rotation at start
            for (int b = 0; b < nb; b++) {
                dBodyID id = b < 9 ? w->body[b] : w->exbody[b - 9]; dMass mm; dBodyGetMass(id, &mm);
                const dReal *R = dBodyGetRotation(id);
                const dReal *P = dBodyGetPosition(id); printf("body %d pos %.9g %.9g %.9g m %.5g c %.4g %.4g %.4g I %.5g %.5g %.5g  %.5g %.5g %.5g  %.5g %.5g %.5g R %.4g %.4g %.4g %.4g %.4g %.4g %.4g %.4g %.4g\n", b, P[0], P[1], P[2], mm.mass, mm.c[0], mm.c[1], mm.c[2],
                       mm.I[0], mm.I[1], mm.I[2], mm.I[4], mm.I[5], mm.I[6], mm.I[8], mm.I[9], mm.I[10],
                       R[0], R[1], R[2], R[4], R[5], R[6], R[8], R[9], R[10]);
            }
        }
        std::vector<double> xs; double a1[6] = {0}; long footsteps = 0, spheresteps = 0; double prevsc = 0;
        while (!w->isfinished) {
            w->run();
            const dReal *p = dBodyGetPosition(w->body[0]);
            if (w->age % 200 == 0) xs.push_back(p[0]);
            footsteps += (w->leftfootcollide == 1) || (w->rightfootcollide == 1);
            spheresteps += w->spherecontacts > prevsc; prevsc = w->spherecontacts;
            if (w->age == 1) for (int j = 0; j < 6; j++) a1[j] = w->angles[j];
            if (k == trace_k && tr && w->age <= trace_n) {
                // every body: position, quaternion, linear and angular velocity (world frame)
                fprintf(tr, "%d", w->age);
                for (int b = 0; b < nb; b++) {
                    dBodyID id = b < 9 ? w->body[b] : w->exbody[b - 9];
                    const dReal *x = dBodyGetPosition(id), *q = dBodyGetQuaternion(id);
                    const dReal *v = dBodyGetLinearVel(id), *om = dBodyGetAngularVel(id);
                    fprintf(tr, " %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g",
                            x[0], x[1], x[2], q[0], q[1], q[2], q[3], v[0], v[1], v[2], om[0], om[1], om[2]);
                }
                for (int j = 1; j <= 6; j++)
                    fprintf(tr, " %.9g %.9g", dJointGetHingeAngle(w->joint[j]), dJointGetHingeAngleRate(w->joint[j]));
                fprintf(tr, " %d %d %d", (int)w->isstanceleft, (int)w->leftfootcollide, (int)w->rightfootcollide);
                for (int j = 0; j < 6; j++) fprintf(tr, " %.9g", w->angles[j]);
                fprintf(tr, " %.0f\n", w->spherecontacts);
            }
        }
        const dReal *p = dBodyGetPosition(w->body[0]);
        float fit = p[0] - w->cumufit;
        fprintf(out, "%d %.17g %.17g %d %d", k, (double)fit, (double)w->fitness, w->age, (int)w->hasfallen);
        for (int j = 0; j < 6; j++) fprintf(out, " %.9g", a1[j]);
        for (double x : xs) fprintf(out, " %.9g", x);
        fprintf(out, "\n");
        fflush(out);
        fprintf(extra, "%d %ld %ld %d\n", k, footsteps, spheresteps, w->age); fflush(extra);
        w->kill();
        k++;
    }
    fclose(out);
    if (tr) fclose(tr);
    return 0;
}
