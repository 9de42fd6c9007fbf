/* bond_style bilinear/cellase -- the cellase bilinear fibre law as a LAMMPS plugin.

   Part of cellase (GPL-2.0-only). Compiled on first use by
   cellase.calculators.lammps_runtime.plugin_library() against the headers
   shipped in the LAMMPS Python wheel; loaded with "plugin load <file>".

   Usage
   -----
     bond_style bilinear/cellase [force-strain|printed]     (default force-strain)
     bond_coeff N r_a K_t K_c                               (r_a > 0, K_t, K_c >= 0)

   Law (identical to cellase/law.py, SPEC section 3)
   -------------------------------------------------
     eps = (r - r_a) / r_a,   K = K_t if eps > 0 else K_c
     E   = 1/2 c K eps^2,     c = r_a ("force-strain") or 1 ("printed")
     T   = dE/dr = c K eps / r_a          (tension, > 0 when stretched)
     LAMMPS fbond = -T / r  (force on atom 1 = fbond * (x1 - x2))

   Required preprocessor symbols (set by lammps_runtime.py):
     CELLASE_LAMMPS_VERSION   the LAMMPS_VERSION string of the running library,
                              e.g. "22 Jul 2025" (LAMMPS compares it with its own)
     LAMMPS_SMALLBIG / LAMMPS_BIGBIG   integer sizes of the library build
*/

#include "atom.h"
#include "bond.h"
#include "comm.h"
#include "error.h"
#include "force.h"
#include "memory.h"
#include "neighbor.h"
#include "utils.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <mpi.h>
#include <string>

#ifndef CELLASE_LAMMPS_VERSION
#error "compile with -DCELLASE_LAMMPS_VERSION=\"<LAMMPS version string>\""
#endif

namespace LAMMPS_NS {

class BondBilinearCellase : public Bond {
 public:
  explicit BondBilinearCellase(class LAMMPS *);
  ~BondBilinearCellase() override;
  void compute(int, int) override;
  void settings(int, char **) override;
  void coeff(int, char **) override;
  double equilibrium_distance(int) override;
  void write_restart(FILE *) override;
  void read_restart(FILE *) override;
  void write_restart_settings(FILE *) override;
  void read_restart_settings(FILE *) override;
  void write_data(FILE *) override;
  double single(int, double, int, int, double &) override;
  void born_matrix(int, double, int, int, double &, double &) override;
  void *extract(const char *, int &) override;

 protected:
  int printed;    // 0: force-strain (c = r_a), 1: printed (c = 1)
  double *r_a, *k_t, *k_c;

  void allocate();
  // tension T and dT/dr of a bond of type t and length r; energy in *e if non-null
  inline double tension(int t, double r, double *e, double *dtdr) const
  {
    const double ra = r_a[t];
    const double eps = (r - ra) / ra;
    const double k = (eps > 0.0) ? k_t[t] : k_c[t];
    const double c = printed ? 1.0 : ra;
    if (e) *e = 0.5 * c * k * eps * eps;
    if (dtdr) *dtdr = c * k / (ra * ra);
    return c * k * eps / ra;
  }
};

/* ---------------------------------------------------------------------- */

BondBilinearCellase::BondBilinearCellase(LAMMPS *lmp) :
    Bond(lmp), printed(0), r_a(nullptr), k_t(nullptr), k_c(nullptr)
{
  writedata = 1;
  born_matrix_enable = 1;
}

BondBilinearCellase::~BondBilinearCellase()
{
  if (allocated) {
    memory->destroy(setflag);
    memory->destroy(r_a);
    memory->destroy(k_t);
    memory->destroy(k_c);
  }
}

/* ---------------------------------------------------------------------- */

void BondBilinearCellase::compute(int eflag, int vflag)
{
  double ebond = 0.0;
  ev_init(eflag, vflag);

  double **x = atom->x;
  double **f = atom->f;
  tagint *tag = atom->tag;
  int **bondlist = neighbor->bondlist;
  const int nbondlist = neighbor->nbondlist;
  const int nlocal = atom->nlocal;
  const int newton_bond = force->newton_bond;

  for (int n = 0; n < nbondlist; n++) {
    const int i1 = bondlist[n][0];
    const int i2 = bondlist[n][1];
    const int type = bondlist[n][2];

    const double delx = x[i1][0] - x[i2][0];
    const double dely = x[i1][1] - x[i2][1];
    const double delz = x[i1][2] - x[i2][2];
    const double rsq = delx * delx + dely * dely + delz * delz;
    if (!(rsq > 0.0) || !std::isfinite(rsq))
      error->one(FLERR,
                 "bond_style bilinear/cellase: bond {}-{} (type {}) has zero or non-finite "
                 "length (r^2 = {}); its force direction is undefined",
                 tag[i1], tag[i2], type, rsq);
    const double r = std::sqrt(rsq);
    const double t = tension(type, r, eflag ? &ebond : nullptr, nullptr);
    const double fbond = -t / r;

    if (newton_bond || i1 < nlocal) {
      f[i1][0] += delx * fbond;
      f[i1][1] += dely * fbond;
      f[i1][2] += delz * fbond;
    }
    if (newton_bond || i2 < nlocal) {
      f[i2][0] -= delx * fbond;
      f[i2][1] -= dely * fbond;
      f[i2][2] -= delz * fbond;
    }
    if (evflag) ev_tally(i1, i2, nlocal, newton_bond, ebond, fbond, delx, dely, delz);
  }
}

/* ---------------------------------------------------------------------- */

void BondBilinearCellase::allocate()
{
  allocated = 1;
  const int np1 = atom->nbondtypes + 1;
  memory->create(r_a, np1, "bond:r_a");
  memory->create(k_t, np1, "bond:k_t");
  memory->create(k_c, np1, "bond:k_c");
  memory->create(setflag, np1, "bond:setflag");
  for (int i = 0; i < np1; i++) {
    setflag[i] = 0;
    r_a[i] = 1.0;
    k_t[i] = k_c[i] = 0.0;
  }
}

/* ---------------------------------------------------------------------- */

void BondBilinearCellase::settings(int narg, char **arg)
{
  if (narg > 1)
    error->all(FLERR,
               "bond_style bilinear/cellase takes at most one argument "
               "(force-strain or printed), got {}",
               narg);
  printed = 0;
  if (narg == 1) {
    if (strcmp(arg[0], "force-strain") == 0)
      printed = 0;
    else if (strcmp(arg[0], "printed") == 0)
      printed = 1;
    else
      error->all(FLERR,
                 "bond_style bilinear/cellase: unknown energy convention '{}'; "
                 "valid: force-strain, printed",
                 arg[0]);
  }
}

/* ---------------------------------------------------------------------- */

void BondBilinearCellase::coeff(int narg, char **arg)
{
  if (narg != 4)
    error->all(FLERR,
               "bond_coeff for bilinear/cellase needs 4 arguments (type r_a K_t K_c), got {}",
               narg);
  if (!allocated) allocate();

  int ilo, ihi;
  utils::bounds_typelabel(FLERR, arg[0], 1, atom->nbondtypes, ilo, ihi, lmp, Atom::BOND);

  const double ra = utils::numeric(FLERR, arg[1], false, lmp);
  const double kt = utils::numeric(FLERR, arg[2], false, lmp);
  const double kc = utils::numeric(FLERR, arg[3], false, lmp);
  if (!(ra > 0.0) || !std::isfinite(ra))
    error->all(FLERR, "bond_coeff {} for bilinear/cellase: r_a = {} must be positive and finite",
               arg[0], ra);
  if (!(kt >= 0.0) || !std::isfinite(kt))
    error->all(FLERR, "bond_coeff {} for bilinear/cellase: K_t = {} must be >= 0 and finite",
               arg[0], kt);
  if (!(kc >= 0.0) || !std::isfinite(kc))
    error->all(FLERR, "bond_coeff {} for bilinear/cellase: K_c = {} must be >= 0 and finite",
               arg[0], kc);

  int count = 0;
  for (int i = ilo; i <= ihi; i++) {
    r_a[i] = ra;
    k_t[i] = kt;
    k_c[i] = kc;
    setflag[i] = 1;
    count++;
  }
  if (count == 0)
    error->all(FLERR, "bond_coeff for bilinear/cellase: no bond type in '{}' (1..{})", arg[0],
               atom->nbondtypes);
}

/* ---------------------------------------------------------------------- */

double BondBilinearCellase::equilibrium_distance(int i)
{
  return r_a[i];
}

/* ---------------------------------------------------------------------- */

// LAMMPS' write_restart/read_restart only call Bond::write_restart()/read_restart():
// the convention flag (the style "settings") is stored in front of the coefficients.

void BondBilinearCellase::write_restart(FILE *fp)
{
  write_restart_settings(fp);
  const int n = atom->nbondtypes;
  fwrite(&r_a[1], sizeof(double), n, fp);
  fwrite(&k_t[1], sizeof(double), n, fp);
  fwrite(&k_c[1], sizeof(double), n, fp);
}

void BondBilinearCellase::read_restart(FILE *fp)
{
  read_restart_settings(fp);
  allocate();
  const int n = atom->nbondtypes;
  if (comm->me == 0) {
    utils::sfread(FLERR, &r_a[1], sizeof(double), n, fp, nullptr, error);
    utils::sfread(FLERR, &k_t[1], sizeof(double), n, fp, nullptr, error);
    utils::sfread(FLERR, &k_c[1], sizeof(double), n, fp, nullptr, error);
  }
  MPI_Bcast(&r_a[1], n, MPI_DOUBLE, 0, world);
  MPI_Bcast(&k_t[1], n, MPI_DOUBLE, 0, world);
  MPI_Bcast(&k_c[1], n, MPI_DOUBLE, 0, world);
  for (int i = 1; i <= n; i++) setflag[i] = 1;
}

void BondBilinearCellase::write_restart_settings(FILE *fp)
{
  fwrite(&printed, sizeof(int), 1, fp);
}

void BondBilinearCellase::read_restart_settings(FILE *fp)
{
  if (comm->me == 0) utils::sfread(FLERR, &printed, sizeof(int), 1, fp, nullptr, error);
  MPI_Bcast(&printed, 1, MPI_INT, 0, world);
}

/* ---------------------------------------------------------------------- */

void BondBilinearCellase::write_data(FILE *fp)
{
  // %.17g round-trips every double exactly
  for (int i = 1; i <= atom->nbondtypes; i++)
    fprintf(fp, "%d %.17g %.17g %.17g\n", i, r_a[i], k_t[i], k_c[i]);
}

/* ---------------------------------------------------------------------- */

double BondBilinearCellase::single(int type, double rsq, int i, int j, double &fforce)
{
  if (!(rsq > 0.0) || !std::isfinite(rsq))
    error->one(FLERR,
               "bond_style bilinear/cellase: bond {}-{} (type {}) has zero or non-finite "
               "length (r^2 = {})",
               atom->tag[i], atom->tag[j], type, rsq);
  const double r = std::sqrt(rsq);
  double e = 0.0;
  const double t = tension(type, r, &e, nullptr);
  fforce = -t / r;
  return e;
}

/* ---------------------------------------------------------------------- */

void BondBilinearCellase::born_matrix(int type, double rsq, int /*i*/, int /*j*/, double &du,
                                      double &du2)
{
  const double r = std::sqrt(rsq);
  du = tension(type, r, nullptr, &du2);
}

/* ---------------------------------------------------------------------- */

void *BondBilinearCellase::extract(const char *str, int &dim)
{
  // per-type arrays, e.g. for fix adapt or other styles querying "r0"
  dim = 1;
  if (strcmp(str, "r0") == 0 || strcmp(str, "r_a") == 0) return (void *) r_a;
  if (strcmp(str, "k_t") == 0) return (void *) k_t;
  if (strcmp(str, "k_c") == 0) return (void *) k_c;
  return nullptr;
}

}    // namespace LAMMPS_NS

/* ----------------------------------------------------------------------
   Plugin registration. lammpsplugin.h is not shipped with the wheel, so the
   struct is declared here with the exact layout of LAMMPS' lammpsplugin_t:
   five C strings, a union of two factory pointers, the dlopen handle.
------------------------------------------------------------------------- */

extern "C" {
typedef void *(cellase_lammpsplugin_factory1)(void *);
typedef void *(cellase_lammpsplugin_factory2)(void *, int, char **);

typedef struct {
  const char *version;
  const char *style;
  const char *name;
  const char *info;
  const char *author;
  union {
    cellase_lammpsplugin_factory1 *v1;
    cellase_lammpsplugin_factory2 *v2;
  } creator;
  void *handle;
} cellase_lammpsplugin_t;

typedef void (*cellase_lammpsplugin_regfunc)(cellase_lammpsplugin_t *, void *);

// the only exported symbol (the library is built with -fvisibility=hidden)
__attribute__((visibility("default"))) void lammpsplugin_init(void *lmp, void *handle,
                                                               void *regfunc);
}

static LAMMPS_NS::Bond *bilinear_cellase_creator(LAMMPS_NS::LAMMPS *lmp)
{
  return new LAMMPS_NS::BondBilinearCellase(lmp);
}

extern "C" void lammpsplugin_init(void *lmp, void *handle, void *regfunc)
{
  cellase_lammpsplugin_t plugin;
  plugin.version = CELLASE_LAMMPS_VERSION;
  plugin.style = "bond";
  plugin.name = "bilinear/cellase";
  plugin.info = "cellase bilinear fibre bond style (force-strain or printed convention)";
  plugin.author = "cellase";
  plugin.creator.v1 = (cellase_lammpsplugin_factory1 *) &bilinear_cellase_creator;
  plugin.handle = handle;
  auto reg = (cellase_lammpsplugin_regfunc) regfunc;
  (*reg)(&plugin, lmp);
}
