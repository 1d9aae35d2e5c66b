#!/bin/bash
# Rebuild KNI 4.3 pieces + kni_check, start katanad's emulator (loopback, free ports, --speed 0,
# temp state), run the check, stop the emulator.
#   run.sh [TRUTH.yaml [ARM.cfg]]   default: an error-free arm, KNI's stock katana6M90A_G.cfg
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd); ROOT=$(cd "$HERE/../.." && pwd)
K=${KNI_WORK:-/tmp/kni}; SRC=$K/kni/KNI_4.3.0; MIRROR=${KNI_MIRROR:-/work/.mirror/uos+katana_driver/repo}
if [ ! -d $SRC ]; then
  mkdir -p $K
  # the doc/ folder holds a blob missing from the mirror: extract everything else
  git -C $MIRROR ls-tree -r --name-only HEAD kni/KNI_4.3.0 | grep -v '/doc/' > $K/files.txt
  git -C $MIRROR archive HEAD $(cat $K/files.txt) | tar -x -C $K
fi
mkdir -p $K/build
for f in Base/CRC Base/cdlSocket Base/cplSerial Base/kmlBase Base/kmlExt Base/kmlMotBase \
         Base/kmlSctBase Base/kmlFactories common/Timer InvKin/KatanaKinematics6M90G \
         InvKin/KatanaKinematicsDecisionAlgorithms; do
  o=$K/build/$(basename $f).o
  [ -f $o ] || nice g++ -std=gnu++14 -O2 -g -w -I$SRC/include -c $SRC/src/$f.cpp -o $o
done
nice g++ -std=gnu++14 -O2 -g -w -I$SRC/include $HERE/kni_check.cpp $K/build/*.o -o $K/kni_check
# the configuration (stock 6M90A_G by default), tool segment (segment4) 150.5 -> 200.0 mm
CFG=${2:-$SRC/configfiles450/katana6M90A_G.cfg}
sed 's/^segment4\t=\t"150.5";/segment4\t=\t"200.0";/' "$CFG" > $K/katana6M90A_G_tool200.cfg
grep -q '^segment4	=	"200.0";' $K/katana6M90A_G_tool200.cfg

printf 'name: ideal\nserial: 450001\nparameters: {}\n' > $K/ideal.yaml
TRUTH=${1:-$K/ideal.yaml}
STATE=$(mktemp -d /tmp/kni/state.XXXX)
LOG=$K/emulator.log
$ROOT/.venv/bin/katanad emulate --truth "$TRUTH" --can-port 0 --tracker-port 0 \
    --kni-port 0 --speed 0 --state $STATE > $LOG 2>&1 &
EMU=$!
trap 'kill $EMU 2>/dev/null; wait $EMU 2>/dev/null || true' EXIT
for i in $(seq 100); do grep -q ready $LOG && break; sleep 0.1; done
cat $LOG
KNI_PORT=$(sed -n 's/.* kni=127\.0\.0\.1:\([0-9]*\) .*/\1/p' $LOG)
TRK_PORT=$(sed -n 's/.* tracker=127\.0\.0\.1:\([0-9]*\) .*/\1/p' $LOG)
$ROOT/.venv/bin/python $HERE/drive.py $K/kni_check $K/katana6M90A_G_tool200.cfg $KNI_PORT $TRK_PORT
